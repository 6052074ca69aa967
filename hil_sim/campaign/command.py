"""`hil-sim campaign MATRIX.toml --out DIR`: scenarios x faults (x controllers x seeds) as
isolated benches, locally or on Dask; campaign.csv, campaign.md, heatmap.png.

Exit status: 0 every expectation holds, 1 one does not (or a run crashed), 2 bad input
(matrix, an unreachable scheduler), 4 stopped by a signal."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_FAIL, EXIT_OK


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("matrix", help="campaign matrix (TOML), e.g. scenarios/campaigns/fault-matrix.toml")
    p.add_argument("--out", "-o", default=None, help="campaign folder (required unless --dry-run)")
    p.add_argument("--jobs", "-j", type=int, default=2, help="runs in parallel (local) / Dask workers (LocalCluster)")
    p.add_argument("--executor", choices=("local", "dask"), default="local",
                   help="local: a pool of run processes on this machine; dask: dask.distributed")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="with --executor dask: an existing scheduler tcp://HOST:PORT (default: a loopback LocalCluster)")
    p.add_argument("--dry-run", action="store_true", help="print the runs as SCENARIO CONTROLLER SEED FAULT and exit")
    p.add_argument("--resume", action="store_true",
                   help="skip runs whose inputs (matrix row, scenario file, calibration, code) are unchanged and finished")
    p.add_argument("--processes", action="store_true",
                   help="run every bench as 5 OS processes (default: the in-process bench where available)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")


def _fail(msg: str) -> int:
    print(f"hil-sim campaign: {msg}", file=sys.stderr)
    return EXIT_BAD_INPUT


def run(args: argparse.Namespace) -> int:
    early = _start_fork_server_early(args)
    try:
        return _run(args)
    finally:
        if early:
            from hil_sim.campaign.zygote import POOL

            POOL.close()         # a campaign that ran no runs (bad input): its fork server killed


def _start_fork_server_early(args: argparse.Namespace) -> bool:
    """A local in-process campaign that will run: its fork server starts warming now, while this
    process reads the matrix (reading it imports numpy, cantools and the DBC: ~0.4 CPU-s that the
    first runs otherwise waited for on top of the warm-up). Not on --resume (perhaps no run)."""
    if args.dry_run or args.resume or args.processes or args.executor != "local" or not args.out \
            or args.jobs < 1:
        return False
    from hil_sim.campaign.zygote import POOL, fork_available

    if not fork_available():
        return False
    POOL.prestart()
    return True


def _run(args: argparse.Namespace) -> int:
    from hil_sim.campaign.matrix import MatrixError, code_version, input_hash, load_matrix

    try:
        matrix = load_matrix(args.matrix)
    except MatrixError as exc:
        return _fail(str(exc))
    if args.dry_run:
        for job in matrix.jobs:
            print(job.dry_run_line())
        return EXIT_OK
    if not args.out:
        return _fail("--out DIR is required (or --dry-run)")
    if args.jobs < 1:
        return _fail(f"--jobs {args.jobs}: expected >= 1")
    if args.scheduler and args.executor != "dask":
        return _fail("--scheduler needs --executor dask")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from hil_sim.campaign.execute import RESULT_FILE, ExecutorError, connect_dask, run_dask, run_local

    client = cluster = None
    if args.executor == "dask":
        try:
            client, cluster = connect_dask(args.scheduler, args.jobs)
        except ExecutorError as exc:
            return _fail(str(exc))
    code = code_version()
    rows: dict[int, dict] = {}
    tasks = []
    for job in matrix.jobs:
        d = (out / "runs" / job.key).resolve()
        h = input_hash(job, code)
        if args.resume:
            try:
                old = json.loads((d / RESULT_FILE).read_text())["row"]
                if old.get("finished") and old.get("input_hash") == h:
                    rows[job.index] = old
                    continue
            except (OSError, ValueError, KeyError):
                pass
        tasks.append((job, d, bool(args.processes), h))
    if tasks:
        _prepare_in_background(fork_runs=client is None and not args.processes)
    t0 = time.monotonic()
    with _Bar(len(matrix.jobs), len(rows), enabled=not args.quiet) as bar:
        def done(job, row):
            rows[job.index] = row
            bar.advance(job, row)

        try:
            if client is not None:
                run_dask(tasks, client, done)
            else:
                run_local(tasks, args.jobs, done)
        finally:
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
    wall = time.monotonic() - t0
    from hil_sim.campaign.report import write_csv, write_heatmap, write_md

    ordered = [rows[j.index] for j in matrix.jobs if j.index in rows]
    write_csv(ordered, out / "campaign.csv")
    write_md(matrix.name, ordered, out / "campaign.md", wall)
    write_heatmap(ordered, out / "heatmap.png")
    n_pass = sum(1 for r in ordered if r.get("passed") is True)
    n_criteria = sum(1 for r in ordered if r.get("criteria_ok") is True)
    print(f"campaign {matrix.name}: {len(ordered)} runs, {n_pass} passed, {len(ordered) - n_pass} not; "
          f"{n_criteria} met their scenario's [pass] criteria; wall {wall:.1f} s; {out / 'campaign.md'}")
    return EXIT_OK if n_pass == len(matrix.jobs) else EXIT_FAIL


def _prepare_in_background(fork_runs: bool) -> None:
    """What the campaign needs later, begun now on the core its set-up leaves idle: the fork
    server's warm-up (`hil_sim.campaign.zygote.POOL`; the workers' first runs wait for it instead
    of starting it) and this process's import of the heatmap's plotting library (a second of CPU
    otherwise spent after the last run, when the other core is idle)."""
    import threading

    def warm_fork_server() -> None:
        from hil_sim.campaign.zygote import POOL, fork_available

        if fork_available():
            POOL.take()

    def import_plotting() -> None:
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot  # noqa: F401
        except Exception:  # noqa: BLE001 - the heatmap reports any real problem itself
            pass

    jobs = ([warm_fork_server] if fork_runs else []) + [import_plotting]
    for fn in jobs:
        threading.Thread(target=fn, name=f"campaign-{fn.__name__}", daemon=True).start()


class _Bar:
    """A rich progress bar over runs (a line per run when stderr is not a terminal)."""

    def __init__(self, total: int, done: int, enabled: bool):
        self.total, self.done, self.enabled = total, done, enabled
        self._p = None

    def __enter__(self):
        if self.enabled and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._p = Progress(TextColumn("[bold]campaign"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                               TextColumn("{task.description}"), console=Console(stderr=True))
            self._p.__enter__()
            self._task = self._p.add_task("", total=self.total, completed=self.done)
        return self

    def advance(self, job, row) -> None:
        self.done += 1
        verdict = "passed" if row.get("passed") is True else row.get("status") or "failed"
        text = f"{job.dry_run_line()}: {verdict}"
        if self._p is not None:
            self._p.update(self._task, advance=1, description=text)
        elif self.enabled:
            print(f"[{self.done}/{self.total}] {text}", file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        if self._p is not None:
            self._p.__exit__(*exc)
