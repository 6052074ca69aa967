"""Scoring a finished bench run: the recording read back, the metrics and pass
criteria of the scenario, the ECU task timing and whether real time was kept
(hil_sim/bench/realtime.py), the plots, and ``summary.json``."""
from __future__ import annotations

import json
from pathlib import Path

from hil_sim.core.jsonsafe import json_default


def score(cfg, out: Path, *, wall_s: float, run_wall_s: float | None, failure: str | None,
          stop_reason: str | None, cpu_processes_s: float, cpu_recorder_s: float,
          signal_name: str | None = None, sim_time_s: float | None = None,
          mode: str = "processes", cpu_run_s: float | None = None, recorder=None):
    """``(summary, recording)``: the summary of one run (written to ``<out>/summary.json``) and
    the recording it was scored on, read once (`hil_sim.recording.Recording`, with its
    ``trace_sha256``; None when it was not read: a signal, or unreadable).

    ``wall_s``: the whole run; ``run_wall_s``: first simulated tick to the plant's end
    (None when the simulation never started); ``cpu_processes_s``: CPU seconds of the
    bus server, plant and ECU processes (start-up included); ``cpu_recorder_s``: of
    this process (recorder, supervision). ``signal_name``: the bench was stopped by that
    signal: ``stopped`` is ``"signal"`` and nothing is scored (reading back a long
    recording takes seconds; ``hil-sim report`` scores it later). ``recorder``: the run's closed
    `Recorder`; when it kept a copy (``keep=True``) the run is scored from that copy, which is
    what reading the file gives (hil_sim/recording/kept.py), else the file is read."""
    from hil_sim.metrics import check_pass, compute_metrics
    from hil_sim.bench.realtime import realtime_block
    from hil_sim.recording import RecordingError, read_recording

    sc = cfg.scenario
    summary = {
        "scenario": sc.name,
        "controller": cfg.controller,
        "clock": cfg.clock,
        "mode": mode,
        "sim_time_s": None,
        "wall_time_s": round(run_wall_s if run_wall_s else wall_s, 3),
        "startup_s": round(wall_s - run_wall_s, 3) if run_wall_s else None,
        "total_wall_s": round(wall_s, 3),
        # a load-independent cost figure
        "cpu_processes_s": round(cpu_processes_s, 3),
        "cpu_recorder_s": round(cpu_recorder_s, 3),
        "cpu_run_s": round(cpu_run_s, 3) if cpu_run_s is not None else None,
        "realtime_factor": None,
        "completed": False,
        "passed": False,
        "faults": [f.format() for f in cfg.faults],
        "out_dir": str(out),
        "recording": str(out / "recording.mcap"),
        "failure": failure,
        "stopped": "signal" if signal_name else stop_reason,
    }
    if signal_name:
        summary["signal"] = signal_name
        summary["sim_time_s"] = round(sim_time_s, 4) if sim_time_s else None    # as the recorder saw it
        summary["criteria"] = []
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=json_default) + "\n")
        return summary, None
    metrics = {}
    rows = []
    rec = None
    try:
        rec = recorder.recording(trace_hash=True) if recorder is not None else None
        if recorder is not None:
            recorder.drop_copy()
        if rec is None:
            rec = read_recording(out / "recording.mcap", trace_hash=True)
        metrics = compute_metrics(rec, sc)
        sim_t = metrics.get("sim_time_s") or rec.sim_time_s
        summary["sim_time_s"] = round(sim_t, 4) if sim_t else sim_t
        if sim_t and summary["wall_time_s"] > 0:
            # simulated time over the wall time of the simulation itself (first tick to
            # the plant's end); start-up and reporting are in startup_s / total_wall_s
            summary["realtime_factor"] = round(sim_t / summary["wall_time_s"], 2)
        summary["task_timing"] = task_timing(rec.events)
        summary["realtime"] = realtime_block(cfg.clock, rec.events)
        passed, rows = check_pass(metrics, sc.pass_criteria)
        summary["completed"] = bool(metrics.get("completed"))
        summary["passed"] = bool(passed) and failure is None and stop_reason is None
        if cfg.plots:
            from hil_sim.plots import make_plots

            summary["plots"] = [str(p) for p in make_plots(rec, out)]
    except RecordingError as exc:
        summary["failure"] = summary["failure"] or f"recording unreadable: {exc}"
        rec = None
    summary.update({k: v for k, v in metrics.items() if k not in summary})
    summary["criteria"] = rows
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=json_default) + "\n")
    return summary, rec


def task_timing(events) -> dict:
    """Per ECU task: runs, p99 execution time, start jitter, deadline misses, the largest start
    lateness (from the ``task_stats`` events the ECUs publish when they stop)."""
    out = {}
    for e in events:
        if e.get("kind") != "task_stats" or not isinstance(e.get("tasks"), dict):
            continue
        for name, st in e["tasks"].items():
            def ms(v):
                return None if v is None or v != v else round(v * 1e3, 3)

            out[f"{e.get('node')}.{name}"] = {
                "runs": st.get("runs"), "p99_ms": ms(st.get("p99_s")), "max_ms": ms(st.get("max_s")),
                "cpu_p99_ms": ms(st.get("cpu_p99_s")), "jitter_p99_ms": ms(st.get("jitter_p99_s")),
                "deadline_misses": st.get("deadline_misses"), "skipped": st.get("skipped"),
                "late_max_ms": ms(st.get("late_max_s"))}
    return out
