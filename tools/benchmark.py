"""Benchmark script: prints the bench's performance figures (run by hand).

    python tools/benchmark.py            # everything (a few minutes)
    python tools/benchmark.py bus plant  # selected sections

Sections: bus (frames/s, latency, virtual ticks/s), plant (plant alone vs real
time), fuzzy (lookup table vs scikit-fuzzy), nlmpc (casadi vs SLSQP, lateral
step times), bench (launch-low-mu end to end: real-time factor, VCU step p99).
Figures are measured on this machine in this run; speed is reported, never
asserted by the tests.
"""
from __future__ import annotations

import importlib
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SECTIONS = {
    "bus": ("tools.bench_bus", "run_benchmarks"),
    "plant": ("tools.bench_plant", "run_benchmark"),
    "fuzzy": ("tools.bench_fuzzy", "run_benchmark"),
    "nlmpc": ("tools.bench_nlmpc", "run_benchmarks"),
}


def bench_end_to_end(scenario: str = "launch-low-mu") -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--scenario", scenario,
                               "--out", str(out), "--quiet", "--no-plots", "-c", f"bench{int(t0) % 100000}"],
                              capture_output=True, text=True, cwd=ROOT)
        wall = time.monotonic() - t0
        summary_path = out / "summary.json"
        if not summary_path.exists():
            return {"error": f"bench exited {proc.returncode}: {proc.stderr.strip()[-400:]}"}
        s = json.loads(summary_path.read_text())
        load = measured_bus_load(out / "recording.mcap", 1.0, float(s.get("sim_time_s") or 2.0) - 1.0)
    return {**load, "scenario": scenario, "exit": proc.returncode, "sim_time_s": s.get("sim_time_s"),
            "wall_time_s": s.get("wall_time_s"), "realtime_factor": s.get("realtime_factor"),
            "command_wall_s": round(wall, 2), "vcu_step_p99_ms": s.get("vcu_step_p99_ms"),
            "passed": s.get("passed")}


def measured_bus_load(recording: Path, t_start: float, t_end: float) -> dict:
    """Bus load of a recorded run over [t_start, t_end), as `hil-sim stats --file` computes it."""
    from hil_sim.replay import load_frames
    from hil_sim.bus.load import Frame, compute_stats

    frames = [Frame.from_message(rf.msg, rf.t_s) for rf in load_frames(recording)]
    rep = compute_stats(frames, 500_000, None, t_start=t_start, t_end=t_end)
    return {"bus_load_exact": round(rep.load_exact, 4), "bus_load_worst_case": round(rep.load_worst, 4),
            "bus_load_window_s": [t_start, t_end]}


def bench_vcu_task(scenario: str = "dlc-low-mu", duration_s: float = 8.0) -> dict:
    """The VCU's 10 ms control task (inputs, every estimator, longitudinal and lateral
    control, outputs) timed per controller by process replay of one recorded run:
    the same recorded inputs for each controller, one process, no bus."""
    from hil_sim.ecu_replay import replay_ecu
    from hil_sim.recording import read_recording
    from hil_sim.core.dbc import load_dbc

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--scenario", scenario, "--duration",
                        str(duration_s), "--out", str(out), "--quiet", "--no-plots", "-c",
                        f"bvcu{int(time.time()) % 100000}"], capture_output=True, text=True, cwd=ROOT)
        rec = read_recording(out / "recording.mcap")
    res = {}
    for controller in ("wosa", "nlmpc", "flc", "smc", "off"):
        r = replay_ecu(rec, "vcu", load_dbc(), options={"controller": controller})
        st = r.task_stats["control"]
        res[controller] = {k: (round(v * 1e3, 3) if isinstance(v, float) and k != "runs" else v) for k, v in st.items()
                           if k in ("runs", "p50_s", "p99_s", "max_s", "mean_s", "cpu_p99_s")}
    res["note"] = "times in ms (keys keep the runtime's _s names); target p99 <= 1 ms"
    return res


def main(argv: list[str]) -> int:
    wanted = argv or list(SECTIONS) + ["vcu", "bench"]
    results = {}
    for name in wanted:
        print(f"== {name}", flush=True)
        try:
            if name == "bench":
                res = bench_end_to_end()
            elif name == "vcu":
                res = bench_vcu_task()
            else:
                mod_name, fn = SECTIONS[name]
                res = getattr(importlib.import_module(mod_name), fn)()
        except KeyError:
            print(f"unknown section {name!r}; expected {', '.join(list(SECTIONS) + ['vcu', 'bench'])}", file=sys.stderr)
            return 2
        except Exception as exc:  # noqa: BLE001 - report and go on with the others
            res = {"error": f"{type(exc).__name__}: {exc}"}
        results[name] = res
        print(json.dumps(res, indent=2, default=str), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
