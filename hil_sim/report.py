"""`hil-sim report FILE.mcap`: metrics, pass check and plots regenerated from a
recording, printed as a table (or JSON with ``--json``).

The pass criteria are the ``[pass]`` table of the scenario stored in the
recording's ``/bench/meta``. Exit status: 0 report written (with ``--check``: 1
when a criterion fails), 2 for a file that is not a readable bench recording
(one line on stderr).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hil_sim import metric_registry
from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_FAIL, EXIT_OK

ROWS = metric_registry.view("report")     # the docs/design.md §8 metrics first, then the extras


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.mcap", help="bench recording")
    p.add_argument("--out", "-o", default=None,
                   help="folder for plots and report.json; None: the recording's folder")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of a table")
    p.add_argument("--no-plots", action="store_true", help="metrics only")
    p.add_argument("--kind", choices=("auto", "longitudinal", "lateral", "all"), default="auto",
                   help="which plot set")
    p.add_argument("--check", action="store_true",
                   help="exit 1 when the scenario's [pass] criteria fail")
    p.add_argument("--allow-truncated", action="store_true",
                   help="report on the complete chunks of a recording whose writer died")


def build_report(rec, out_dir: Path | None, plots: bool = True, kind: str = "auto") -> dict:
    """Metrics, pass check and plots of one recording, as a JSON-able dict."""
    from hil_sim.metrics import ScenarioInfo, check_pass, compute_metrics

    metrics = compute_metrics(rec)
    info = ScenarioInfo.from_any(rec.meta.get("scenario"))
    passed, rows = (None, [])
    if info.pass_criteria:
        passed, rows = check_pass(metrics, info.pass_criteria)
    files: list[str] = []
    if plots and out_dir is not None:
        from hil_sim.plots import make_plots
        files = [str(p) for p in make_plots(rec, out_dir, kind=kind)]
    return {
        "file": str(rec.path), "scenario": rec.scenario_name, "controller": rec.controller,
        "clock": rec.meta.get("clock"), "channel": rec.channel,
        "frames": len(rec.frames), "truth_samples": rec.truth.n, "events": len(rec.events),
        "decode_errors": rec.recorder_stats.get("decode_errors"),
        "truncated": rec.truncated, "metrics": metrics, "passed": passed, "criteria": rows,
        "plots": files,
    }


def print_report(report: dict, console=None) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    con = console or Console()
    m = report["metrics"]
    head = (f"[bold]{escape(str(report['scenario']))}[/bold]  "
            f"controller [bold]{escape(str(report['controller']))}[/bold]  "
            f"{report['frames']} frames, {report['truth_samples']} truth samples, "
            f"{report['events']} events")
    if report.get("decode_errors"):
        head += f", [yellow]{report['decode_errors']} undecodable frames[/yellow]"
    if report.get("truncated"):
        head += "  [red](truncated recording)[/red]"
    con.print(head)
    t = Table(title="metrics", title_justify="left")
    t.add_column("metric")
    t.add_column("value", justify="right")
    t.add_column("name", style="dim")
    for metric in ROWS:
        if metric.name in m:
            t.add_row(escape(metric.title), escape(metric.format(m[metric.name])), metric.name)
    con.print(t)
    if m.get("completed") is False:
        con.print(f"not completed: {escape(str(m.get('completed_reason')))}")
    if report["criteria"]:
        c = Table(title="pass criteria", title_justify="left")
        for col in ("criterion", "limit", "value", "result"):
            c.add_column(col)
        for r in report["criteria"]:
            res = "[green]pass[/green]" if r["ok"] else f"[red]FAIL[/red] {escape(str(r['reason']))}"
            limit = str(r["limit"]).lower() if isinstance(r["limit"], bool) else str(r["limit"])
            c.add_row(escape(r["criterion"]), escape(f"{r['op']} {limit}"),
                      escape(metric_registry.fmt_value(r["metric"], r["value"])), res)
        con.print(c)
        con.print("[bold green]PASSED[/bold green]" if report["passed"] else "[bold red]FAILED[/bold red]")
    else:
        con.print("no [pass] criteria in the recording's scenario")
    if report["plots"]:
        con.print(f"{len(report['plots'])} plots in {escape(str(Path(report['plots'][0]).parent))}")


def run(args: argparse.Namespace) -> int:
    from hil_sim.recording import RecordingError, read_recording

    try:
        rec = read_recording(args.file, allow_truncated=args.allow_truncated)
    except RecordingError as exc:
        print(f"hil-sim report: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    out_dir = Path(args.out) if args.out else rec.path.parent
    try:
        report = build_report(rec, out_dir, plots=not args.no_plots, kind=args.kind)
    except (ValueError, RecordingError) as exc:
        print(f"hil-sim report: {args.file}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"hil-sim report: cannot write to {out_dir}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    except OSError as exc:
        print(f"hil-sim report: cannot write {out_dir / 'report.json'}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print_report(report)
    if args.check and report["passed"] is False:
        return EXIT_FAIL
    return EXIT_OK
