"""Benchmark script: prints the bench's performance figures (run by hand).

    python tools/benchmark.py            # everything (a few minutes)
    python tools/benchmark.py bus plant  # selected sections

Sections: bus (frames/s, latency, virtual ticks/s), plant (plant alone vs real
time), fuzzy (lookup table vs scikit-fuzzy), nlmpc (casadi vs SLSQP, lateral
step times), record (scoring a run from the recorder's copy vs reading its file, the
frame codec vs cantools, a truth record written as sent vs encoded again: tools/bench_record.py), bench (launch-low-mu end to end: real-time factor, VCU step p99),
modes (the 5-process and the in-process bench side by side on launch-low-mu and
dlc-high-mu, alternating, ``--repeats N`` each (default 3): real-time factors, their
medians and the ratio in-process / processes; CPU seconds per simulated second
of each mode without start-up, from a full and a 0.5 s run), campaign (the 8-run campaign
scenarios/campaigns/throughput-8.toml, 8 s manoeuvres, with ``--jobs 2`` in-process, the
default, and with ``--processes``, alternating, ``--repeats N`` each (default 1), plus the
in-process runs in fresh interpreters (``HILSIM_CAMPAIGN_FORK=0``, no fork server): wall
time, CPU seconds, simulated seconds per wall second and the ratios in-process / processes).
Figures are measured on this machine in this run; speed is reported, never
asserted by the tests.

The campaign section also splits each campaign's wall time into its runs phase (from the first
run's start to the last run's end, from the runs' ``result.json``) and the fixed part around it
(the command's start-up, the fork server's warm-up, the report), and gives the throughput of
the runs phase: what a long campaign (100 runs, ``--matrix
scenarios/campaigns/throughput-100.toml``) converges to, as its fixed part is paid once.

``--cpus 0`` runs every section on CPU 0 only (the benches inherit the affinity): the two modes
on one core, where the in-process bench runs anyway and the 5 processes can no longer spread
over two; ``python tools/benchmark.py modes --cpus 0`` beside ``python tools/benchmark.py modes``
shows how much of the process bench's speed is its second core.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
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
    "record": ("tools.bench_record", "run_benchmark"),
}
ALL_SECTIONS = list(SECTIONS) + ["vcu", "bench", "modes", "campaign"]     # in the order they run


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


SHORT_S = 0.5     # the start-up-only run that CPU per simulated second is measured against


def _run_mode(scenario: str, in_process: bool, tag: str, duration_s: float | None = None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        argv = [sys.executable, "-m", "hil_sim", "bench", "--scenario", scenario, "--out", str(out), "--quiet",
                "--no-plots", "-c", f"bm{tag}{int(time.time() * 1000) % 1000000}"]
        if in_process:
            argv.append("--in-process")
        if duration_s is not None:
            argv += ["--duration", str(duration_s)]
        proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT)
        path = out / "summary.json"
        if not path.exists():
            return {"error": f"bench exited {proc.returncode}: {proc.stderr.strip()[-300:]}"}
        s = json.loads(path.read_text())
    return {"realtime_factor": s.get("realtime_factor"), "wall_time_s": s.get("wall_time_s"),
            "sim_time_s": s.get("sim_time_s"),
            "cpu_s": round((s.get("cpu_processes_s") or 0.0) + (s.get("cpu_recorder_s") or 0.0), 2),
            "passed": s.get("passed")}


def bench_modes(scenarios=("launch-low-mu", "dlc-high-mu"), repeats: int = 3) -> dict:
    """Both bench modes side by side in one sitting, alternating so that both see the same load."""
    from statistics import median

    out: dict = {}
    for scenario in scenarios:
        runs: dict[str, list] = {"processes": [], "in-process": []}
        for i in range(repeats):
            for mode in ("processes", "in-process"):
                r = _run_mode(scenario, mode == "in-process", f"{i}{mode[0]}")
                runs[mode].append(r)
                print(f"  {scenario} {mode:10s} run {i + 1}: x{r.get('realtime_factor')} real time, "
                      f"{r.get('cpu_s')} CPU-s{'' if 'error' not in r else ' ' + r['error']}", flush=True)
        # CPU per simulated second without start-up: a full run minus a start-up-only run, per mode
        # (what a saturated machine, e.g. a campaign with --jobs = cores, is limited by)
        cpu_per_sim_s = {}
        for mode in ("processes", "in-process"):
            short = _run_mode(scenario, mode == "in-process", f"s{mode[0]}", SHORT_S)
            full = [r for r in runs[mode] if "cpu_s" in r and r.get("sim_time_s")]
            if "cpu_s" in short and full:
                per = [(r["cpu_s"] - short["cpu_s"]) / (r["sim_time_s"] - SHORT_S) for r in full]
                cpu_per_sim_s[mode] = round(median(per), 3)
        rtf = {m: [r["realtime_factor"] for r in rs if r.get("realtime_factor")] for m, rs in runs.items()}
        med = {m: (median(v) if v else None) for m, v in rtf.items()}
        pairs = [b / a for a, b in zip(rtf["processes"], rtf["in-process"]) if a and b]
        out[scenario] = {
            "realtime_factor": rtf, "median": med,
            "ratio_of_medians": round(med["in-process"] / med["processes"], 2)
            if med["processes"] and med["in-process"] else None,
            "median_pair_ratio": round(median(pairs), 2) if pairs else None,
            "cpu_s_median": {m: median([r["cpu_s"] for r in rs if "cpu_s" in r] or [0]) for m, rs in runs.items()},
            "cpu_s_per_sim_s": cpu_per_sim_s,
            "cpu_ratio_processes_over_in_process": round(cpu_per_sim_s["processes"] / cpu_per_sim_s["in-process"], 2)
            if len(cpu_per_sim_s) == 2 and cpu_per_sim_s["in-process"] > 0 else None}
        print(f"  {scenario}: median x{med['processes']} (processes) vs x{med['in-process']} (in-process): "
              f"ratio {out[scenario]['ratio_of_medians']}; CPU-s per simulated s {cpu_per_sim_s} "
              f"(processes / in-process {out[scenario]['cpu_ratio_processes_over_in_process']})", flush=True)
    return out


CAMPAIGN_MATRIX = ROOT / "scenarios" / "campaigns" / "throughput-8.toml"
CAMPAIGN_MODES = {                   # name -> (--modes name, extra arguments, extra environment)
    "in-process": ("in-process", [], {}),
    "processes": ("processes", ["--processes"], {}),
    "in-process, fresh interpreters": ("fresh", [], {"HILSIM_CAMPAIGN_FORK": "0"}),
}
MODE_NAMES = {short: name for name, (short, _args, _env) in CAMPAIGN_MODES.items()}    # --modes name -> name


def _run_campaign(mode: str, out: Path, jobs: int, matrix: Path = CAMPAIGN_MATRIX) -> dict:
    """One campaign in ``mode``; wall and CPU (the campaign and every process under it)."""
    import csv
    import os
    import resource

    _short, extra, env_add = CAMPAIGN_MODES[mode]
    argv = [sys.executable, "-m", "hil_sim", "campaign", str(matrix), "--out", str(out), "--jobs",
            str(jobs), "--quiet", *extra]
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, env={**os.environ, **env_add})
    wall = time.monotonic() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    try:
        with open(out / "campaign.csv") as f:
            rows = list(csv.DictReader(f))
    except OSError:
        return {"error": f"campaign exited {proc.returncode}: {proc.stderr.strip()[-300:]}"}
    sim_s = 0.0
    for r in rows:
        try:
            sim_s += float(json.loads(Path(r["run_dir"], "summary.json").read_text()).get("sim_time_s") or 0.0)
        except (OSError, ValueError):
            pass
    phase_s = runs_phase_s([Path(r["run_dir"]) for r in rows])
    return {"exit": proc.returncode, "runs": len(rows), "passed": sum(r["passed"] == "True" for r in rows),
            "wall_s": round(wall, 1), "cpu_s": round(cpu, 1), "sim_s": round(sim_s, 2),
            "sim_s_per_wall_s": round(sim_s / wall, 3) if wall > 0 else None,
            "cpu_s_per_run": round(cpu / len(rows), 2) if rows else None,
            "runs_phase_s": round(phase_s, 2) if phase_s else None,
            "fixed_s": round(wall - phase_s, 2) if phase_s else None,
            "runs_phase_sim_s_per_wall_s": round(sim_s / phase_s, 3) if phase_s else None,
            "traces": [r["trace_sha256"] for r in rows]}


def runs_phase_s(run_dirs: list[Path]) -> float | None:
    """Seconds from the first run's start to the last run's end of a finished campaign: each run's
    end is its ``result.json``'s modification time, its start that minus the row's ``wall_s``
    (the campaign's own timing of the run). None when a run has no readable result."""
    starts, ends = [], []
    for d in run_dirs:
        p = d / "result.json"
        try:
            end = p.stat().st_mtime
            wall = float(json.loads(p.read_text())["row"]["wall_s"])
        except (OSError, ValueError, KeyError, TypeError):
            return None
        starts.append(end - wall)
        ends.append(end)
    if not ends:
        return None
    span = max(ends) - min(starts)
    return span if span > 0 else None


def bench_campaign(repeats: int = 1, jobs: int = 2, matrix: Path = CAMPAIGN_MATRIX, modes=None) -> dict:
    """The campaign in each mode, alternating (so that all see the same load), in one sitting."""
    from statistics import median

    modes = list(modes or CAMPAIGN_MODES)
    runs: dict[str, list] = {m: [] for m in modes}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            for mode in modes:
                r = _run_campaign(mode, Path(tmp) / f"{i}-{mode.split(',')[0]}", jobs, matrix)
                runs[mode].append(r)
                print(f"  campaign {mode:32s} {i + 1}: {r.get('wall_s')} s wall ({r.get('fixed_s')} s fixed), "
                      f"{r.get('cpu_s')} CPU-s, {r.get('sim_s_per_wall_s')} simulated s per wall s "
                      f"({r.get('runs_phase_sim_s_per_wall_s')} in the runs phase), "
                      f"{r.get('passed')}/{r.get('runs')} passed"
                      f"{'' if 'error' not in r else ' ' + r['error']}", flush=True)
    ok = {m: [r for r in rs if "error" not in r] for m, rs in runs.items()}
    keys = ("wall_s", "cpu_s", "sim_s_per_wall_s", "cpu_s_per_run", "fixed_s", "runs_phase_sim_s_per_wall_s")
    med = {m: {k: (median([r[k] for r in rs if r.get(k) is not None]) if any(r.get(k) is not None for r in rs)
                   else None) for k in keys}
           if rs else None for m, rs in ok.items()}
    traces = {m: rs[0]["traces"] for m, rs in ok.items() if rs}
    ref = next(iter(traces.values()), None)

    def ratio(a: str, b: str, key: str):
        if not (med.get(a) and med.get(b) and med[a][key] and med[b][key]):
            return None
        return round(med[a][key] / med[b][key], 2)
    pairs = [a["sim_s_per_wall_s"] / b["sim_s_per_wall_s"]
             for a, b in zip(ok.get("in-process", []), ok.get("processes", []))
             if a["sim_s_per_wall_s"] and b["sim_s_per_wall_s"]]
    try:
        matrix_name = str(Path(matrix).resolve().relative_to(ROOT))
    except ValueError:
        matrix_name = str(matrix)
    out = {"matrix": matrix_name, "jobs": jobs, "repeats": repeats, "median": med,
           "throughput_ratio_in_process_over_processes": ratio("in-process", "processes", "sim_s_per_wall_s"),
           "runs_phase_throughput_ratio": ratio("in-process", "processes", "runs_phase_sim_s_per_wall_s"),
           "median_pair_throughput_ratio": round(median(pairs), 2) if pairs else None,
           "cpu_ratio_processes_over_in_process": ratio("processes", "in-process", "cpu_s"),
           "fork_server_throughput_gain": ratio("in-process", "in-process, fresh interpreters", "sim_s_per_wall_s"),
           # None when fewer than two modes ran: nothing to compare
           "same_traces_in_every_mode": all(t == ref for t in traces.values()) if len(traces) > 1 else None}
    print(f"  campaign: throughput in-process / processes {out['throughput_ratio_in_process_over_processes']} "
          f"(pairs: {out['median_pair_throughput_ratio']}; runs phase: {out['runs_phase_throughput_ratio']}); "
          f"CPU processes / in-process "
          f"{out['cpu_ratio_processes_over_in_process']}; fork server vs fresh interpreters "
          f"{out['fork_server_throughput_gain']}; same traces: {out['same_traces_in_every_mode']}", flush=True)
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python tools/benchmark.py",
        description="Print the bench's performance figures, measured on this machine in this run "
                    "(speed is reported, never asserted by the tests). Compare figures as ratios "
                    "taken in one sitting: machines and their load differ by 2-3x.",
        epilog="sections: bus (frames/s, latency), plant (plant alone vs real time), fuzzy (lookup "
               "table vs scikit-fuzzy), nlmpc (casadi vs SLSQP), record (the recorder's copy, the frame "
               "codec), vcu (VCU task timing), bench (launch-low-mu end to end), modes (in-process vs "
               "5 processes, alternating), campaign (a campaign in each mode, alternating). "
               "Examples: python tools/benchmark.py modes campaign --repeats 3; "
               "python tools/benchmark.py campaign --matrix scenarios/campaigns/throughput-100.toml "
               "--modes in-process processes")
    p.add_argument("sections", nargs="*", metavar="SECTION", help=f"what to run (default: all): {', '.join(ALL_SECTIONS)}")
    p.add_argument("--repeats", type=int, default=None, metavar="N",
                   help="runs per mode for modes (default 3) and campaign (default 1)")
    p.add_argument("--matrix", type=Path, default=CAMPAIGN_MATRIX, metavar="TOML",
                   help="the campaign section's matrix (default scenarios/campaigns/throughput-8.toml)")
    p.add_argument("--jobs", type=int, default=2, metavar="N", help="the campaign section's --jobs (default 2)")
    p.add_argument("--cpus", default=None, metavar="LIST",
                   help="run every section on these CPUs only, e.g. 0 or 0,1 (os.sched_setaffinity: the "
                        "benches' children inherit it); --cpus 0 compares the two bench modes on one core, "
                        "where the 5 processes cannot spread over two (default: all this process may use)")
    p.add_argument("--modes", nargs="+", choices=list(MODE_NAMES), default=None, metavar="MODE",
                   help=f"the campaign section's modes, of {', '.join(MODE_NAMES)} (fresh: in-process runs in "
                        "fresh interpreters, no fork server); default all")
    return p


def parse_cpus(text: str) -> set[int]:
    """``--cpus``: a comma-separated list of CPU numbers this process may run on."""
    try:
        cpus = {int(c) for c in text.split(",") if c.strip()}
    except ValueError:
        raise ValueError(f"--cpus {text}: expected CPU numbers such as 0 or 0,1") from None
    allowed = os.sched_getaffinity(0)
    if not cpus or not cpus <= allowed:
        raise ValueError(f"--cpus {text}: expected a non-empty subset of this process's CPUs {sorted(allowed)}")
    return cpus


def pin(cpus: set[int]) -> None:
    """Run this process, and so every bench it starts, on ``cpus`` only."""
    os.sched_setaffinity(0, cpus)


def main(argv: list[str]) -> int:
    p = _parser()
    try:
        args = p.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    unknown = [s for s in args.sections if s not in ALL_SECTIONS]
    if unknown:
        print(f"{p.prog}: unknown section {unknown[0]!r}; expected {', '.join(ALL_SECTIONS)}", file=sys.stderr)
        return 2
    if args.repeats is not None and args.repeats < 1:
        print(f"{p.prog}: --repeats {args.repeats}: expected >= 1", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print(f"{p.prog}: --jobs {args.jobs}: expected >= 1", file=sys.stderr)
        return 2
    if "campaign" in (args.sections or ALL_SECTIONS) and not args.matrix.is_file():
        print(f"{p.prog}: --matrix {args.matrix}: no such file", file=sys.stderr)
        return 2
    if args.cpus is not None:
        try:
            cpus = parse_cpus(args.cpus)
        except ValueError as exc:
            print(f"{p.prog}: {exc}", file=sys.stderr)
            return 2
        pin(cpus)
        print(f"== pinned to CPUs {','.join(map(str, sorted(cpus)))} (every bench below runs there)", flush=True)
    results = {}
    for name in args.sections or ALL_SECTIONS:
        print(f"== {name}", flush=True)
        try:
            if name == "bench":
                res = bench_end_to_end()
            elif name == "vcu":
                res = bench_vcu_task()
            elif name == "modes":
                res = bench_modes(repeats=args.repeats or 3)
            elif name == "campaign":
                modes = [MODE_NAMES[m] for m in args.modes] if args.modes else None
                res = bench_campaign(repeats=args.repeats or 1, jobs=args.jobs, matrix=args.matrix, modes=modes)
            else:
                mod_name, fn = SECTIONS[name]
                res = getattr(importlib.import_module(mod_name), fn)()
        except Exception as exc:  # noqa: BLE001 - report and go on with the others
            res = {"error": f"{type(exc).__name__}: {exc}"}
        results[name] = res
        print(json.dumps(res, indent=2, default=str), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
