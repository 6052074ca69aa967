"""What scoring and recording a run cost: the recorder's own copy against reading the file
back, the compiled frame codec against cantools, a side record written as the bus carried it
against encoding it again, a frame decoded as it is recorded against at close.

``python -m tools.bench_record [REC.mcap]`` (default: a fresh 8 s in-process ``dlc-high-mu`` run)
writes the recording's frames, truth and events again through a `Recorder` that keeps its copy,
then times, best of ``repeats``, in one sitting:

- ``Recorder.recording()`` (the copy) vs ``read_recording(path)`` (the file): CPU-s for the run;
- `FrameCodec` encode/decode vs cantools ``encode``/``decode_simple``, µs per call, every DBC message;
- ``Recorder.write_side`` of a truth record with and without ``sent_json``, µs per record;
- the frames through a recorder that decodes live (``decode=True``: each frame as it is written) and
  one that defers it to the close (the process bench's), µs per frame with the close, and deferred
  with each millisecond's frames handed over at once (``write_fields_many``: the in-process bench's).

`run_benchmark()` returns the same figures as a dict.
"""
from __future__ import annotations

import itertools
import json
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _fresh_recording(tmp: Path) -> Path:
    out = tmp / "run"
    subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--scenario", "dlc-high-mu", "--duration", "8",
                    "--in-process", "--out", str(out), "--quiet", "--no-plots", "-c",
                    f"brec{int(time.time() * 1000) % 1000000}"], capture_output=True, text=True, cwd=ROOT)
    return out / "recording.mcap"


def _plain(v):
    return v.item() if hasattr(v, "item") else v


def _frame_fields(src) -> list[tuple]:
    """The `Recorder.write_fields` arguments of every frame of ``src`` (a `Recording`)."""
    f = src.frames
    return [(float(f.t_s[i]), int(f.id[i]), bool(f.extended[i]), bool(f.remote_frame[i]), bool(f.error_frame[i]),
             bool(f.fd[i]), int(f.dlc[i]), f.data[i], str(f.process[i])) for i in range(len(f))]


def _rewrite(src, path: Path):
    """``src`` (a `Recording`) written again through a keeping recorder, closed: (recorder, truth rows)."""
    from hil_sim.core.dbc import load_dbc
    from hil_sim.recording import Recorder

    rec = Recorder(path, load_dbc(), src.channel, decode="deferred", keep=True)
    for fields in _frame_fields(src):
        rec.write_fields(*fields)
    rows = [{k: _plain(src.truth[k][i]) for k in src.truth} for i in range(src.truth.n)]
    for row in rows:
        rec.write_side("/plant/truth", row["t_s"], row)
    for e in src.events:
        rec.write_side("/events", e.get("t_s", 0.0), e)
    rec.close()
    return rec, rows


def _write_frames(frames: list, path: Path, db, channel: str, decode, batched: bool = False) -> None:
    """``frames`` (`_frame_fields`) through a recorder decoding ``decode`` (True: each frame as it is
    written; "deferred": all at close), closed; ``batched``: each millisecond's frames in one
    ``write_fields_many``."""
    from hil_sim.recording import Recorder

    rec = Recorder(path, db, channel, decode=decode)
    if batched:
        write_many = rec.write_fields_many
        for _ms, group in itertools.groupby(frames, key=lambda f: int(f[0] * 1000.0)):
            write_many(list(group))
    else:
        write = rec.write_fields
        for fields in frames:
            write(*fields)
    rec.close()


def _cpu(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def _per_call_us(fn, number: int, repeats: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeats)) / number * 1e6


def run_benchmark(recording: str | None = None, repeats: int = 5, verbose: bool = True) -> dict:
    from hil_sim.bus import protocol as P
    from hil_sim.core.codec import FrameCodec
    from hil_sim.core.dbc import load_dbc
    from hil_sim.core.jsonsafe import loads
    from hil_sim.recording import Recorder, read_recording

    res: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src_path = Path(recording) if recording else _fresh_recording(tmp)
        src = read_recording(src_path)
        rec, rows = _rewrite(src, tmp / "again.mcap")
        copy_s = _cpu(lambda: rec.recording(trace_hash=True), repeats)
        file_s = _cpu(lambda: read_recording(tmp / "again.mcap", trace_hash=True), repeats)
        res["score_read"] = {"frames": len(src.frames), "sim_time_s": round(src.sim_time_s, 3),
                             "copy_cpu_s": round(copy_s, 4), "file_cpu_s": round(file_s, 4),
                             "file_over_copy": round(file_s / copy_s, 2)}

        db = load_dbc()
        frames = _frame_fields(src)
        live = _cpu(lambda: _write_frames(frames, tmp / "live.mcap", db, src.channel, True), repeats)
        deferred = _cpu(lambda: _write_frames(frames, tmp / "deferred.mcap", db, src.channel, "deferred"), repeats)
        batched = _cpu(lambda: _write_frames(frames, tmp / "batched.mcap", db, src.channel, "deferred", True), repeats)
        res["decode_us_per_frame"] = {"frames": len(frames), "live": round(live / len(frames) * 1e6, 2),
                                      "deferred": round(deferred / len(frames) * 1e6, 2),
                                      "deferred_batched": round(batched / len(frames) * 1e6, 2)}

        enc_new = enc_ct = dec_new = dec_ct = 0.0
        for m in db.messages:
            codec = FrameCodec(m)
            values = {s.name: (s.minimum + s.maximum) / 2 if s.minimum is not None and s.maximum is not None else 0
                      for s in m.signals}
            data = bytes(codec.encode(values))
            enc_new += _per_call_us(lambda: codec.encode(values), 500, repeats)
            enc_ct += _per_call_us(lambda: m.encode(values, scaling=True, padding=False, strict=False), 500, repeats)
            dec_new += _per_call_us(lambda: codec.decode(data), 500, repeats)
            dec_ct += _per_call_us(lambda: m.decode_simple(data, decode_choices=False, scaling=True), 500, repeats)
        n = len(db.messages)
        res["codec_us_per_call"] = {"messages": n, "encode": round(enc_new / n, 2), "cantools_encode": round(enc_ct / n, 2),
                                    "decode": round(dec_new / n, 2), "cantools_decode": round(dec_ct / n, 2)}

        row = rows[len(rows) // 2]
        sent = P.unpack_side(P.pack_side("/plant/truth", 0, row)[P.HEADER.size:])[2]
        payload = loads(sent)
        side = Recorder(tmp / "side.mcap", db, "eawd0", decode=False)
        as_sent = _per_call_us(lambda: side.write_side("/plant/truth", 1.0, payload, sent_json=sent), 1000, repeats)
        encoded = _per_call_us(lambda: side.write_side("/plant/truth", 1.0, payload), 1000, repeats)
        side.close()
        res["truth_record_us"] = {"fields": len(row), "as_sent": round(as_sent, 2), "encoded_again": round(encoded, 2)}
    if verbose:
        s = res["score_read"]
        print(f"scoring a run of {s['sim_time_s']} s ({s['frames']} frames): recorder's copy {s['copy_cpu_s']} CPU-s, "
              f"the file read back {s['file_cpu_s']} CPU-s ({s['file_over_copy']}x)")
        c = res["codec_us_per_call"]
        print(f"frame codec, mean over {c['messages']} messages: encode {c['encode']} us (cantools {c['cantools_encode']}), "
              f"decode {c['decode']} us (cantools {c['cantools_decode']})")
        t = res["truth_record_us"]
        print(f"a truth record of {t['fields']} fields to the recorder: {t['as_sent']} us as sent, "
              f"{t['encoded_again']} us encoded again")
        d = res["decode_us_per_frame"]
        print(f"a frame recorded and decoded (close included): {d['live']} us decoding live, "
              f"{d['deferred']} us deferred to the close, {d['deferred_batched']} us so with each ms's "
              f"frames at once")
    return res


if __name__ == "__main__":
    print(json.dumps(run_benchmark(sys.argv[1] if len(sys.argv) > 1 else None), indent=2))
