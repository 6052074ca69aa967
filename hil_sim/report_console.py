"""The summary table printed at the end of a bench run (rich)."""
from __future__ import annotations

from rich.console import Console
from rich.table import Table

KEY_METRICS = (
    ("max_abs_beta_deg", "peak |beta|", "deg"),
    ("yaw_rate_mse", "yaw-rate MSE (7.1)", "(rad/s)^2"),
    ("max_abs_lateral_deviation_m", "peak lateral deviation", "m"),
    ("max_slip_front", "peak slip front (t > 0.5 s)", "-"),
    ("max_slip_rear", "peak slip rear (t > 0.5 s)", "-"),
    ("mean_traction_force_n", "mean traction force", "N"),
    ("fx_tracking_rmse_n", "Fx tracking RMSE", "N"),
    ("fx_tracking_steady_rmse_n", "Fx tracking RMSE, settled target", "N"),
    ("final_speed_kph", "final speed", "km/h"),
    ("max_abs_ay_g", "peak |Ay|", "g"),
    ("cones_hit", "cones hit", "-"),
    ("vcu_step_p99_ms", "VCU step p99", "ms"),
)


def fmt_value(v) -> str:
    """A metric for a table: '-' for None, yes/no for booleans, 4 significant digits."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def print_summary(summary: dict, quiet: bool = False) -> None:
    console = Console(stderr=False, highlight=False)
    t = Table(title=f"{summary.get('scenario')} | controller {summary.get('controller')} | "
                    f"clock {summary.get('clock')}", show_lines=False)
    t.add_column("metric")
    t.add_column("value", justify="right")
    t.add_column("unit")
    t.add_column("criterion")
    crit = {row["metric"]: row for row in summary.get("criteria", []) or []}
    for key, label, unit in KEY_METRICS:
        row = crit.get(key)
        mark = ""
        if row:
            mark = f"{row['op']} {fmt_value(row['limit'])} " + ("[green]ok[/]" if row["ok"] else "[red]FAIL[/]")
        t.add_row(label, fmt_value(summary.get(key)), unit, mark)
    for key, row in crit.items():
        if key not in {k for k, _, _ in KEY_METRICS}:
            t.add_row(key, fmt_value(row.get("value")), "",
                      f"{row['op']} {fmt_value(row['limit'])} " + ("[green]ok[/]" if row["ok"] else "[red]FAIL[/]"))
    t.add_row("sim time / wall time", f"{fmt_value(summary.get('sim_time_s'))} / {fmt_value(summary.get('wall_time_s'))}", "s", "")
    t.add_row("real-time factor", fmt_value(summary.get("realtime_factor")), "x", "")
    timing = summary.get("task_timing") or {}
    if timing:
        misses = sum(int(v.get("deadline_misses") or 0) for v in timing.values())
        worst = max(timing.items(), key=lambda kv: kv[1].get("p99_ms") or 0.0)
        t.add_row("task p99 (worst task)", f"{fmt_value(worst[1].get('p99_ms'))}", "ms", worst[0])
        if summary.get("clock") == "wall":
            jit = max((v.get("jitter_p99_ms") or 0.0) for v in timing.values())
            t.add_row("deadline misses / start jitter p99", f"{misses} / {fmt_value(jit)}", "- / ms", "")
    t.add_row("completed", fmt_value(summary.get("completed")), "", "")
    verdict = "[green]PASSED[/]" if summary.get("passed") else "[red]FAILED[/]"
    t.add_row("result", verdict, "", "")
    console.print(t)
    console.print(f"run folder: {summary.get('out_dir')}  (summary.json, recording.mcap, plots, logs/)")
