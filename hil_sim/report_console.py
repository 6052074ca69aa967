"""The summary table printed at the end of a bench run (rich)."""
from __future__ import annotations

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from hil_sim import metric_registry

KEY_METRICS = metric_registry.view("console")


def fmt_value(v) -> str:
    """A value without a metric of its own: '-' for None, yes/no for booleans, 4 significant digits."""
    return metric_registry.fmt_value("", v)


def realtime_text(block: dict | None) -> str | None:
    """The console's "real time" row: ``kept``, ``LOST: VCU.control started 132 ms late at
    t = 3.21 s``, or for a stall that hit several of a node's tasks ``LOST: VCU stalled:
    control, uds started up to 224 ms late at t = 6.62 s``; None without a block (an old
    summary)."""
    if not block:
        return None
    kept = block.get("kept")
    if kept is None:
        return "unknown (no task lateness reported)"
    w = block.get("worst")
    if kept and block.get("clock") != "wall":
        return "kept (virtual clock: by construction)"
    if kept or not w:
        return "kept"
    if w.get("t_s") is not None:
        at = f"at t = {w['t_s']:.2f} s"
    elif w.get("ecu_t_s") is not None:
        at = f"at ECU time {w['ecu_t_s']:.2f} s"
    else:
        at = ""
    stalled = w.get("stalled_tasks") or []
    if len(stalled) > 1:          # the whole process stalled: say so, not only its last task
        return (f"LOST: {w['node']} stalled: {', '.join(stalled)} started up to "
                f"{w['lateness_ms']:.0f} ms late {at}").rstrip()
    return f"LOST: {w['node']}.{w['task']} started {w['lateness_ms']:.0f} ms late {at}".rstrip()


def result_text(summary: dict) -> str:
    """The result row's words: PASSED, FAILED, or on the wall clock with real time lost
    "FAILED (real time lost)" (the criteria still decide: the verdict is the same)."""
    if summary.get("passed"):
        return "PASSED"
    rt = summary.get("realtime") or {}
    if summary.get("clock") == "wall" and rt.get("kept") is False:
        return "FAILED (real time lost)"
    return "FAILED"


def print_summary(summary: dict, quiet: bool = False) -> None:
    console = Console(stderr=False, highlight=False)
    t = Table(title=f"{summary.get('scenario')} | controller {summary.get('controller')} | "
                    f"clock {summary.get('clock')}", show_lines=False)
    t.add_column("metric")
    t.add_column("value", justify="right")
    t.add_column("unit")
    t.add_column("criterion")
    crit = {row["metric"]: row for row in summary.get("criteria", []) or []}
    for m in KEY_METRICS:
        row = crit.get(m.name)
        mark = ""
        if row:
            mark = f"{row['op']} {m.format(row['limit'])} " + ("[green]ok[/]" if row["ok"] else "[red]FAIL[/]")
        t.add_row(escape(m.label), m.format(summary.get(m.name)), m.unit, mark)
    for key, row in crit.items():
        if key not in {m.name for m in KEY_METRICS}:
            m = metric_registry.BY_NAME.get(key)
            t.add_row(escape(m.label if m else key), metric_registry.fmt_value(key, row.get("value")),
                      m.unit if m else "",
                      f"{row['op']} {fmt_value(row['limit'])} " + ("[green]ok[/]" if row["ok"] else "[red]FAIL[/]"))
    t.add_row("sim time / wall time", f"{fmt_value(summary.get('sim_time_s'))} / {fmt_value(summary.get('wall_time_s'))}", "s", "")
    t.add_row("real-time factor", metric_registry.fmt_value("realtime_factor", summary.get("realtime_factor")), "x", "")
    timing = summary.get("task_timing") or {}
    if timing:
        misses = sum(int(v.get("deadline_misses") or 0) for v in timing.values())
        worst = max(timing.items(), key=lambda kv: kv[1].get("p99_ms") or 0.0)
        t.add_row("task p99 (worst task)", f"{fmt_value(worst[1].get('p99_ms'))}", "ms", worst[0])
        if summary.get("clock") == "wall":
            jit = max((v.get("jitter_p99_ms") or 0.0) for v in timing.values())
            t.add_row("deadline misses / start jitter p99", f"{misses} / {fmt_value(jit)}", "- / ms", "")
    rt_text = realtime_text(summary.get("realtime"))
    if rt_text is not None:
        lost = rt_text.startswith("LOST")
        t.add_row("real time", f"[red]{escape(rt_text)}[/]" if lost else escape(rt_text), "", "")
    if "completed" not in crit and "completed" not in {m.name for m in KEY_METRICS}:   # once, criterion or not
        t.add_row("completed", metric_registry.fmt_value("completed", summary.get("completed")), "", "")
    verdict = "[green]PASSED[/]" if summary.get("passed") else f"[red]{result_text(summary)}[/]"
    t.add_row("result", verdict, "", "")
    console.print(t)
    console.print(f"run folder: {summary.get('out_dir')}  (summary.json, recording.mcap, plots, logs/)")
