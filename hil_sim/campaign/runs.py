"""One bench run through the bench package's Python API, and the run read back.

`run_bench` builds the bench's own configuration (`hil_sim.bench.add_arguments` /
`make_config` validate scenario, faults and overrides exactly as ``hil-sim bench`` does) and
runs it with `hil_sim.bench.make_bench` in this process; the in-process lockstep bench (issue 12) is
used when the bench offers ``--in-process`` and ``processes`` is false. `BenchRun` gives the
summary, the ``/events``, decoded signals, the plant truth and `trace_sha256`.
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import os
from pathlib import Path

import numpy as np

SCENARIO_OVERRIDES = ("mu", "yaw_ref_limit", "slip_control", "fx_adjust", "tv_enable", "mz_ftv_surface", "noise")


class RunError(RuntimeError):
    """The run could not be set up (bad scenario, fault spec or override); one line."""


@functools.lru_cache(maxsize=1)
def _parser() -> argparse.ArgumentParser:
    from hil_sim.bench import add_arguments

    p = argparse.ArgumentParser(prog="hil-sim bench", add_help=False)
    add_arguments(p)
    return p


def in_process_available() -> bool:
    """True when the bench offers the in-process lockstep mode (issue 12)."""
    return any("--in-process" in a.option_strings for a in _parser()._actions)


def bench_argv(scenario: str | os.PathLike, *, faults=(), duration_s: float | None = None,
               controller: str | None = None, seed: int | None = None, out_dir: str | os.PathLike,
               channel: str, processes: bool = False, plots: bool = False) -> list[str]:
    """The ``hil-sim bench`` arguments of one run (quiet, virtual clock)."""
    argv = ["--scenario", str(scenario), "--out", str(out_dir), "-c", str(channel), "--quiet", "--clock", "virtual"]
    if not plots:
        argv.append("--no-plots")
    for f in faults:
        argv += ["--fault", str(f)]
    if duration_s is not None:
        argv += ["--duration", repr(float(duration_s))]
    if controller:
        argv += ["--controller", controller]
    if seed is not None:
        argv += ["--seed", str(int(seed))]
    if not processes and in_process_available():
        argv.append("--in-process")
    return argv


def run_bench(scenario: str | os.PathLike, *, out_dir: str | os.PathLike, channel: str, faults=(),
              duration_s: float | None = None, controller: str | None = None, seed: int | None = None,
              processes: bool = False, plots: bool = False, **overrides) -> "BenchRun":
    """Run one bench (virtual clock) into ``out_dir`` and return it read back.

    ``overrides``: scenario overrides of `hil_sim.scenario.apply_overrides` (mu, noise,
    slip_control, ...): the overridden scenario is written to ``out_dir/scenario.toml``.
    Raises `RunError` for bad input (the bench's one-line message)."""
    from hil_sim.bench import BenchInputError, make_bench, make_config

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    unknown = set(overrides) - set(SCENARIO_OVERRIDES)
    if unknown:
        raise RunError(f"unknown scenario override(s) {', '.join(sorted(unknown))}; "
                       f"expected {', '.join(SCENARIO_OVERRIDES)}")
    if overrides:
        scenario = write_overridden_scenario(scenario, overrides, out / "scenario.toml")
    argv = bench_argv(scenario, faults=faults, duration_s=duration_s, controller=controller, seed=seed,
                      out_dir=out, channel=channel, processes=processes, plots=plots)
    try:
        args = _parser().parse_args(argv)
    except SystemExit:
        raise RunError(f"bad bench arguments: {' '.join(argv)}") from None
    try:
        cfg = make_config(args)         # the bench's own validation, one line
    except BenchInputError as exc:
        raise RunError(str(exc)) from None
    bench = make_bench(cfg)
    code = bench.run()
    return BenchRun(out, exit_code=code, recording=bench.recording)


def write_overridden_scenario(scenario, overrides: dict, path: Path) -> Path:
    from hil_sim.core.config import to_builtins
    from hil_sim.scenario import ScenarioError, apply_overrides, load_scenario

    try:
        sc = apply_overrides(load_scenario(scenario), **overrides)
    except (ScenarioError, TypeError) as exc:
        raise RunError(str(exc)) from None
    data = to_builtins(sc)
    data.pop("source", None)
    path.write_text(toml_dumps(data))
    return path


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if not (isinstance(v, float) and not math.isfinite(v)) else ("inf" if v > 0 else "-inf")
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items() if x is not None) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def toml_dumps(data: dict, prefix: str = "") -> str:
    """A small TOML writer for plain config dicts (tables, arrays of scalars/arrays/inline tables)."""
    lines, tables = [], []
    for k, v in data.items():
        if v is None:
            continue
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{json.dumps(k)} = {_toml_value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{prefix}.{json.dumps(k)}" if prefix else json.dumps(k)
        out += f"\n[{name}]\n" + toml_dumps(v, name)
    return out


def trace_sha256(recording: str | os.PathLike) -> str:
    """sha256 of the raw CAN frames of a recording: log time (ns), ID and payload of every frame
    on a ``/can/`` topic, in log-time order (channel-independent: the same run gives the same
    value on any executor and channel). The value `read_recording(..., trace_hash=True)` gives,
    from the frames alone (`hil_sim.recording.reader.frames_trace_sha256`)."""
    from hil_sim.recording.reader import frames_trace_sha256

    return frames_trace_sha256(recording)


class BenchRun:
    """A finished run folder: ``summary``, ``events()``, ``signal()``, ``truth()``, ``recording``."""

    def __init__(self, out_dir: str | os.PathLike, exit_code: int | None = None, recording=None):
        """``recording``: the run's `hil_sim.recording.Recording` when already read (the bench's
        summary reads it): then the file is not read again."""
        self.out_dir = Path(out_dir)
        self.exit_code = exit_code
        self.recording = self.out_dir / "recording.mcap"
        self._rec = recording

    def __repr__(self) -> str:
        return f"BenchRun({str(self.out_dir)!r}, exit_code={self.exit_code})"

    @functools.cached_property
    def summary(self) -> dict:
        p = self.out_dir / "summary.json"
        try:
            return json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise RunError(f"{p}: no summary ({exc})") from None

    @property
    def rec(self):
        """The recording (`hil_sim.recording.Recording`), read once."""
        if self._rec is None:
            from hil_sim.recording import read_recording

            self._rec = read_recording(self.recording, require_truth=False)
        return self._rec

    def events(self, kind: str | None = None) -> list[dict]:
        """The recording's ``/events`` (dicts with ``t_s`` and ``kind``), in time order."""
        evs = sorted(self.rec.events, key=lambda e: float(e.get("t_s") or 0.0))
        return [e for e in evs if kind is None or e.get("kind") == kind]

    def dtc_events(self, code: str | None = None, node: str | None = None) -> list[dict]:
        return [e for e in self.events("dtc") if (code is None or e.get("code") == code)
                and (node is None or e.get("node") == node)]

    def signal(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t_s, values)`` of a decoded signal ``"MESSAGE.Signal"`` (physical values; the DBC's
        value names map to them with `signal_value`)."""
        msg, _, sig = name.partition(".")
        if not sig:
            raise KeyError(f"{name!r}: expected MESSAGE.Signal")
        if not self.rec.has_message(msg):
            raise KeyError(f"{name}: no {msg} frames in {self.recording}")
        table = self.rec.message(msg)
        return np.asarray(table.t_s), np.asarray(table[sig])

    def signal_value(self, name: str, value) -> float:
        """A DBC value name of signal ``name`` (case-insensitive, e.g. "safe") or a number -> the number."""
        if not isinstance(value, str):
            return float(value)
        from hil_sim.core.dbc import load_dbc

        msg, _, sig = name.partition(".")
        try:
            choices = load_dbc().get_message_by_name(msg).get_signal_by_name(sig).choices or {}
        except KeyError:
            raise KeyError(f"{name}: not a signal of the DBC") from None
        for num, label in choices.items():
            if str(label).lower() == value.strip().lower():
                return float(num)
        try:
            return float(value)
        except ValueError:
            raise KeyError(f"{name}: no value named {value!r} (DBC: {', '.join(map(str, choices.values()))})") from None

    def truth(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t_s, values)`` of a ``/plant/truth`` field, e.g. ``"beta_rad"``."""
        tr = self.rec.truth
        if not tr.has(name):
            raise KeyError(f"{name}: no truth field of that name in {self.recording}")
        return np.asarray(tr.t_s), np.asarray(tr[name], dtype=float)

    @functools.cached_property
    def trace_sha256(self) -> str:
        if self._rec is not None and self._rec.trace_sha256:
            return self._rec.trace_sha256        # computed as the file was read (the same value)
        return trace_sha256(self.recording)
