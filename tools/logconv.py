"""`hil-sim convert IN OUT`: convert between bench recordings and CAN logs.

- MCAP recording -> any log python-can writes, chosen by OUT's suffix
  (``.log`` candump -L, ``.asc``, ``.blf``, ``.csv``, ``.trc``, ``.txt``);
- a log python-can reads (``.log``, ``.asc``, ``.blf``, ``.csv``, ``.trc``) ->
  MCAP with the raw ``/can/<channel>`` topic (``--decode`` adds the decoded
  ``/<channel>/<Message>`` topics from the DBC), or -> another log format;
- ``.mf4`` (ASAM MDF 4) in or out through python-can's MF4 reader/writer, which need
  asammdf: the optional extra ``[mdf]`` (``pip install 'eawd-hil-sim[mdf]'``); without it
  one line says so (exit 2);
- ``--repair IN OUT``: a damaged recording (its writer died, so it has no footer,
  or a chunk is corrupt) -> a finished MCAP holding every chunk that validates,
  before and after a bad one; says how many chunks and messages were lost.

Exit status: 0 done, 2 bad input (one line on stderr).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import can

from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_OK

MDF_SUFFIXES = (".mf4",)
MDF_INSTALL = "pip install 'eawd-hil-sim[mdf]'"

EPILOG = f"""\
Formats (by suffix): .mcap (bench recording), .log (candump -L), .asc, .blf,
.csv, .trc, .txt (write only), .mf4 (ASAM MDF 4: needs asammdf, the optional
extra [mdf]: {MDF_INSTALL}).

Examples:
  hil-sim convert runs/x/recording.mcap trace.log      # candump log for canplayer
  hil-sim convert trace.blf trace.mcap --decode        # a foreign log -> recording
  hil-sim convert runs/x/recording.mcap trace.mf4      # MDF 4 (with [mdf])

Exit status: 0 done; 2 bad input (one line), an extra not installed."""


def check_mdf_available(*paths: Path) -> None:
    """ValueError (one line) when a path is MF4 and asammdf is not importable."""
    if not any(p.suffix.lower() in MDF_SUFFIXES for p in paths):
        return
    import importlib.util

    try:
        found = importlib.util.find_spec("asammdf") is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        raise ValueError(f"MF4 files need asammdf, which is not installed: {MDF_INSTALL}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.epilog = EPILOG
    p.add_argument("input", metavar="IN", help="recording (.mcap) or log (.log, .asc, .blf, .csv, .trc, "
                                               ".mf4 with the [mdf] extra)")
    p.add_argument("output", metavar="OUT", help="output file; its suffix picks the format")
    p.add_argument("--repair", action="store_true",
                   help="recover a truncated or corrupt MCAP: copy every chunk that validates into a finished file OUT")
    p.add_argument("--channel", default=None,
                   help="channel name: which /can/<channel> of an MCAP input, the channel written into "
                        "a log, or the /can/<channel> topic of an MCAP output; None: from the input, else eawd0")
    p.add_argument("--decode", action="store_true",
                   help="log -> MCAP: also write the decoded message topics (DBC)")
    p.add_argument("--allow-truncated", action="store_true",
                   help="MCAP input whose writer died: convert its complete chunks")


def _is_mcap(path: Path) -> bool:
    return path.suffix.lower() == ".mcap"


def _read_input(src: Path, channel: str | None, allow_truncated: bool) -> tuple[list[can.Message], list[str], str]:
    """(messages, senders, channel) of the input."""
    from hil_sim.recording import DEFAULT_CHANNEL, RecordingError, read_recording

    if _is_mcap(src):
        try:
            rec = read_recording(src, require_truth=False, allow_truncated=allow_truncated, channel=channel)
        except RecordingError as exc:
            raise ValueError(str(exc)) from None
        if len(rec.frames) == 0:
            raise ValueError(f"{src}: no /can/{rec.channel} frames in the recording")
        return list(rec.frames.messages(channel=rec.channel)), list(rec.frames.sender), rec.channel
    if not src.is_file():
        raise ValueError(f"{src}: no such file")
    from hil_sim.replay_source import ReplayError, read_log

    try:
        msgs = read_log(src)
    except ReplayError as exc:
        raise ValueError(str(exc)) from None
    if not msgs:
        raise ValueError(f"{src}: no frames in the file")
    first = next((m.channel for m in msgs if isinstance(m.channel, str) and m.channel), None)
    return msgs, [""] * len(msgs), channel or first or DEFAULT_CHANNEL


def convert(src: Path, dst: Path, *, channel: str | None = None, decode: bool = False,
            allow_truncated: bool = False) -> int:
    """Convert ``src`` to ``dst`` (formats by suffix); returns the number of frames.
    ``ValueError`` with a one-line message for bad input."""
    if src.resolve() == dst.resolve():
        raise ValueError(f"{dst}: output must differ from the input")
    check_mdf_available(src, dst)
    msgs, senders, ch = _read_input(src, channel, allow_truncated)
    if _is_mcap(dst):
        from hil_sim.recording import Recorder
        with Recorder(dst, None, ch, decode=decode) as rec:
            for m, s in zip(msgs, senders):
                rec.write_frame(m, s)
        return len(msgs)
    out_channel = channel or ch
    try:
        writer = can.Logger(str(dst))
    except ValueError as exc:          # unknown suffix
        raise ValueError(f"{dst}: {exc}") from None
    except (ImportError, NotImplementedError) as exc:     # a writer whose package is missing
        raise ValueError(f"{dst}: {exc}") from None
    with writer:
        for m in msgs:
            m.channel = out_channel
            writer.on_message_received(m)
    return len(msgs)


def run(args: argparse.Namespace) -> int:
    src, dst = Path(args.input), Path(args.output)
    if args.repair:
        from hil_sim.recording import RecordingError, repair_recording
        if not (_is_mcap(src) and _is_mcap(dst)):
            print("hil-sim convert: --repair works on MCAP files: IN.mcap OUT.mcap", file=sys.stderr)
            return EXIT_BAD_INPUT
        try:
            res = repair_recording(src, dst)
        except RecordingError as exc:
            print(f"hil-sim convert: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(f"{dst}: {res.messages} messages on {res.channels} channels recovered, {res.lost}"
              + (f" ({res.reason})" if res.reason else " (the input was complete)"))
        return EXIT_OK
    try:
        n = convert(src, dst, channel=args.channel, decode=args.decode, allow_truncated=args.allow_truncated)
    except ValueError as exc:
        print(f"hil-sim convert: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"hil-sim convert: {dst}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"{dst}: {n} frames")
    return EXIT_OK
