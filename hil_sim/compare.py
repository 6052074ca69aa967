"""`hil-sim compare`: run controllers x scenarios and compare them (chapter 7).

Each cell is one `hil-sim bench` run in its own process on its own bus channel,
up to the number of cores at once (``--in-process``: each cell an in-process bench). Writes ``compare.md`` and ``compare.csv``
(yaw-rate MSE (7.1), peak body side slip, peak lateral acceleration, peak
lateral speed, lateral deviation, completed, VCU step p99), bar charts like
Figs 7.1-7.2 and overlay plots like Figs 7.3-7.5, and states the dissertation's
ranking beside ours.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from ecu.vcu.options import CONTROLLERS
from hil_sim import metric_registry
from hil_sim.core.childenv import child_env
from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_ERROR, EXIT_FAIL, EXIT_OK

DEFAULT_CONTROLLERS = tuple(c for c in CONTROLLERS if c != "off")
DEFAULT_SCENARIOS = ("dlc-high-mu", "dlc-low-mu")

COLUMNS = metric_registry.view("compare")           # the table's columns
RANKED = metric_registry.view("compare_ranked")    # ranked, best first (all: smaller is better)

# Chapter 7 as printed: best first. Note 7.3 contradicts 7.1: "A comparison of the
# MSE's showed that the SMC performed the best in tracking the yaw target".
DISSERTATION_RANKING = {
    "dlc-high-mu": {
        "yaw_rate_mse": "flc < wosa ~ smc < nlmpc (7.1: FLC best, NLMPC worst, WOSA and SMC in the middle, "
                        "similar; Fig 7.1)",
        "max_abs_beta_deg": "all similar (7.2, Fig 7.3)",
        "max_abs_ay_g": "all very similar (Fig 7.4)",
        "max_abs_vy_m_s": "all similar (Fig 7.5)",
    },
    "dlc-low-mu": {
        "yaw_rate_mse": "nlmpc < smc ~ flc < wosa (7.1: NLMPC best, WOSA worst, SMC and FLC in the middle; "
                        "Fig 7.2)",
        "max_abs_beta_deg": "nlmpc least (Fig 7.3)",
        "max_abs_ay_g": "nlmpc significantly lowest (Fig 7.4)",
        "max_abs_vy_m_s": "nlmpc significantly lowest (Fig 7.5)",
    },
}
DISSERTATION_NOTE = ("Dissertation 7.3 (summary) says instead that the SMC tracked the yaw target best; "
                     "7.1 and Figs 7.1-7.2 give the rankings above. The dissertation's MSE values "
                     "are only in the figures (not reproduced in the text).")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controllers", nargs="+", default=list(DEFAULT_CONTROLLERS),
                   choices=CONTROLLERS, help="controllers to compare")
    p.add_argument("--scenarios", nargs="+", default=list(DEFAULT_SCENARIOS), help="scenario names or paths")
    p.add_argument("--out", "-o", default="runs/compare", help="output folder")
    p.add_argument("--jobs", "-j", type=int, default=os.cpu_count() or 2, help="runs at once")
    p.add_argument("--no-yaw-ref-limit", action="store_true",
                   help="unlimited yaw reference (default: the scenarios' setting, limited on low mu)")
    p.add_argument("--in-process", action="store_true",
                   help="run each cell as an in-process bench (hil-sim bench --in-process): the same traces, faster")
    p.add_argument("--quiet", "-q", action="store_true")


def run(args: argparse.Namespace) -> int:
    from hil_sim.scenario import ScenarioError, load_scenario, resolve_scenario_path

    try:
        for s in args.scenarios:
            load_scenario(resolve_scenario_path(s))
    except ScenarioError as exc:
        print(f"hil-sim compare: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.jobs < 1:
        print("hil-sim compare: --jobs must be >= 1", file=sys.stderr)
        return EXIT_BAD_INPUT
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cells = [(s, c) for s in args.scenarios for c in args.controllers]
    results: dict[tuple, dict] = {}
    t0 = time.monotonic()
    pid = os.getpid()

    def one(idx: int, scenario: str, controller: str) -> dict:
        name = f"{Path(scenario).stem}-{controller}"
        run_dir = out / name
        argv = [sys.executable, "-m", "hil_sim", "bench", "--scenario", scenario, "--controller", controller,
                "--out", str(run_dir), "--quiet", "-c", f"cmp{pid}-{idx}"]
        if args.no_yaw_ref_limit:
            argv.append("--no-yaw-ref-limit")
        if getattr(args, "in_process", False):
            argv.append("--in-process")
        proc = subprocess.run(argv, capture_output=True, text=True, env=child_env())
        summary_path = run_dir / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        summary["exit_code"] = proc.returncode
        summary.update(actuator_metrics(summary.get("recording")))
        if proc.returncode >= 2:
            summary["error"] = (proc.stderr.strip().splitlines() or ["?"])[-1]
        return summary

    from hil_sim.progress import Progress

    with Progress(len(cells), label="compare runs", enabled=not args.quiet) as progress, \
            ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(one, i, s, c): (s, c) for i, (s, c) in enumerate(cells)}
        done = 0
        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            done += 1
            progress.update(done)
    wall = time.monotonic() - t0
    write_tables(out, args.scenarios, args.controllers, results, wall)
    write_charts(out, args.scenarios, args.controllers, results)
    print((out / "compare.md").read_text())
    if any(r.get("exit_code", 3) >= 2 for r in results.values()):
        return EXIT_ERROR
    return EXIT_OK if all(r.get("completed") for r in results.values()) else EXIT_FAIL


def actuator_metrics(recording_path) -> dict:
    """Actuator effort/chattering not in summary.json: share of VCU_Lateral frames with
    |MzCmd| at the (6.17) bound, and the total variation per second of the TV-motor torque
    commands (both axles, MCU_x_InvCmd.TvTorqueCmd) inside the manoeuvre [N m/s]."""
    out = {"mz_saturation_share": None, "tv_torque_total_variation_per_s": None}
    if not recording_path or not Path(recording_path).exists():
        return out
    try:
        import numpy as np

        from hil_sim.metrics import manoeuvre_window
        from hil_sim.recording import read_recording
        rec = read_recording(recording_path)
        t0, t1, _ = manoeuvre_window(rec.truth)
        lat = rec.messages.get("VCU_Lateral")
        if lat is not None and lat.n and "MzCmd" in lat:
            sel = (lat.t_s >= t0) & (lat.t_s <= t1)
            mz = np.abs(np.asarray(lat["MzCmd"], float)[sel])
            if mz.size:
                bound = float(mz.max()) if mz.max() > 0 else 1.0
                try:
                    from ecu.control.lateral.calibration import load_lateral_calibration
                    bound = float(load_lateral_calibration().lateral.mz_max_nm)
                except Exception:  # noqa: BLE001 - the lateral package is optional here
                    pass
                out["mz_saturation_share"] = float(np.mean(mz >= 0.99 * bound))
        tv = 0.0
        span = None
        for axle in ("F", "R"):
            m = rec.messages.get(f"MCU_{axle}_InvCmd")
            if m is None or not m.n or "TvTorqueCmd" not in m:
                continue
            sel = (m.t_s >= t0) & (m.t_s <= t1)
            cmd = np.asarray(m["TvTorqueCmd"], float)[sel]
            cmd = cmd[np.isfinite(cmd)]
            if cmd.size > 1:
                tv += float(np.sum(np.abs(np.diff(cmd))))
                span = float(m.t_s[sel][-1] - m.t_s[sel][0])
        if span:
            out["tv_torque_total_variation_per_s"] = tv / span
    except Exception:  # noqa: BLE001 - a bad recording must not break the table
        pass
    return out




def _md(text: str) -> str:
    """A table cell: '|' escaped (labels such as 'peak |beta|')."""
    return str(text).replace("|", "\\|")


def ranking(scenario: str, controllers, results, metric: str) -> str:
    vals = [(results[(scenario, c)].get(metric), c) for c in controllers
            if results.get((scenario, c), {}).get(metric) is not None]
    vals.sort(reverse=metric_registry.BY_NAME[metric].better == metric_registry.HIGHER)
    return " < ".join(c for _, c in vals) if vals else "-"


def write_tables(out: Path, scenarios, controllers, results, wall_s: float) -> None:
    with open(out / "compare.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scenario", "controller"] + [m.name for m in COLUMNS] + ["exit_code", "run_dir"])
        for s in scenarios:
            for c in controllers:
                r = results.get((s, c), {})
                w.writerow([s, c] + [r.get(m.name) for m in COLUMNS] + [r.get("exit_code"), r.get("out_dir")])
    lines = [f"# Controller comparison ({len(results)} runs, {wall_s:.0f} s wall)", "",
             "Ours: this bench (plant/, closed-loop path driver, CAN, TV actuators). Dissertation: "
             "CarSim/Simulink, chapter 7. Smaller is better for every ranked metric. "
             "Chattering: total variation per second of the command inside the manoeuvre. "
             "VCU control task p99 is wall time with all the runs' processes sharing the cores "
             "(compare runs several benches at once), so it is higher than in a single run.", ""]
    for s in scenarios:
        lines += [f"## {s}", "", "| controller | " + " | ".join(_md(m.title) for m in COLUMNS) + " |",
                  "|---" * (len(COLUMNS) + 1) + "|"]
        for c in controllers:
            r = results.get((s, c), {})
            cells = [m.format(r.get(m.name)) for m in COLUMNS]
            if r.get("error"):
                cells[-1] += f" (error: {r['error']})"
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
        lines.append("")
        key = Path(s).stem
        diss = DISSERTATION_RANKING.get(key, {})
        lines += ["| ranking (best first) | ours | dissertation |", "|---|---|---|"]
        for m in RANKED:
            lines.append(f"| {_md(m.label)} | **{ranking(s, controllers, results, m.name)}** | "
                         f"{_md(diss.get(m.name, 'n/a'))} |")
        lines.append("")
        not_done = [c for c in controllers if results.get((s, c), {}).get("completed") is False]
        if not_done:
            lines.append("Not completed: " + ", ".join(
                f"{c} ({results[(s, c)].get('completed_reason', '?')})" for c in not_done) + ".")
            lines.append("")
    lines += [DISSERTATION_NOTE, ""]
    (out / "compare.md").write_text("\n".join(lines) + "\n")


def write_charts(out: Path, scenarios, controllers, results) -> None:
    from hil_sim.plots import bar_chart, overlay_plots
    from hil_sim.recording import RecordingError, read_recording

    for s in scenarios:
        key = Path(s).stem
        table = {c: results.get((s, c), {}) for c in controllers}
        for m in RANKED[:4]:
            bar_chart(table, m.name, out / f"{key}-{m.name}.png", title=f"{key}: {m.title}")
        recs = []
        for c in controllers:
            path = table[c].get("recording")
            if path and Path(path).exists():
                try:
                    recs.append((c, read_recording(path)))
                except RecordingError:
                    pass
        if recs:
            overlay_plots(recs, out, prefix=key)
