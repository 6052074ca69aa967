"""Running `hil-sim bench` from the bench tests: a unique channel per run (so runs and other
benches on the machine never meet), several runs at a time, and the raw CAN trace of a run."""
from __future__ import annotations

import json
import subprocess
import sys
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from hil_sim.recording import read_recording

ROOT = Path(__file__).resolve().parents[2]


def channel() -> str:
    return "t" + uuid.uuid4().hex[:8]


def bench(out: Path, *args: str, timeout: float = 600.0) -> tuple[subprocess.CompletedProcess, dict]:
    """One bench run into ``out``; returns the process and its summary ({} if none was written)."""
    argv = [sys.executable, "-m", "hil_sim", "bench", "--out", str(out), "--quiet", "-c", channel(), *args]
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=timeout)
    p = out / "summary.json"
    return proc, (json.loads(p.read_text()) if p.exists() else {})


def bench_many(jobs: list[tuple[Path, tuple[str, ...]]], parallel: int = 2):
    """Several bench runs, ``parallel`` at a time (each on its own channel); results in order."""
    with ThreadPoolExecutor(parallel) as pool:
        return list(pool.map(lambda job: bench(job[0], *job[1]), jobs))


def raw_trace(recording: Path, end_s: float | None = None) -> list[tuple]:
    """The raw CAN frames of a recording as (time, id, sender, data) up to ``end_s``."""
    f = read_recording(recording).frames
    keep = np.ones(len(f.t_s), dtype=bool) if end_s is None else f.t_s <= end_s
    sender = np.asarray(f.sender)
    return [(float(f.t_s[i]), int(f.id[i]), str(sender[i]), bytes(f.data[i])) for i in np.flatnonzero(keep)]


def wait_until_running(channel: str, deadline: float, min_time_s: float = 0.5) -> None:
    """Wait until the bench's virtual clock on ``channel`` has passed ``min_time_s`` (asked of
    the bus server). The recording trails the server's clock by what is still in flight."""
    from hil_sim.bus.control import Control, ControlError

    while time.monotonic() < deadline:
        time.sleep(0.2)
        try:
            with Control(channel, connect_timeout_s=0.5) as c:
                if c.stats()["time_s"] >= min_time_s:
                    return
        except (ControlError, OSError):
            pass
    raise AssertionError(f"the bench on {channel} never reached t = {min_time_s} s")


def no_processes_left(channel_or_out: str) -> bool:
    """No process on the machine names ``channel_or_out`` in its command line."""
    ps = subprocess.run(["ps", "-ww", "-eo", "args"], capture_output=True, text=True).stdout
    return not [ln for ln in ps.splitlines() if channel_or_out in ln and "ps -eo" not in ln]
