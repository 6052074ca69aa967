"""Run the campaign's jobs: each run in its own process and folder, locally or on Dask.

`run_job` is the unit of work of both executors: it starts one process of its own (forked
from a warmed zygote, `hil_sim.campaign.zygote`, or a fresh interpreter) that runs the bench
through the API (`hil_sim.campaign.runs.run_bench`) and evaluates it
(`hil_sim.campaign.expect.evaluate`), and returns the run's row (a dict). A run whose
process dies, or whose bench fails, is a row saying so; it never stops the campaign. On Dask
the same function runs on a worker: the run folder is written there, the row comes back.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import traceback
import uuid
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from hil_sim.campaign.matrix import Job
from hil_sim.core.childenv import child_env
from hil_sim.core.exitcodes import EXIT_STOPPED

RESULT_FILE = "result.json"
COLUMNS = ("scenario", "controller", "seed", "fault", "detected", "detection_ms", "dtc", "reaction_ok",
           "completed", "max_abs_beta_deg", "max_abs_lateral_deviation_m", "passed", "trace_sha256", "run_dir",
           "dtc_node", "limit_ms", "within_limit", "safe_state", "safe_ok", "expectation", "status",
           "exit_code", "wall_s", "why", "criteria_ok")


class ExecutorError(RuntimeError):
    """The executor cannot start (e.g. a Dask scheduler that cannot be reached); one line."""


_RUNNING: set = set()               # the run processes of this process's executor threads
_RUNNING_LOCK = threading.Lock()
_STOPPING = threading.Event()       # set by stop_running: no run process starts any more (this campaign)


def _campaign_starts() -> None:
    """A new campaign in this process: a stop of an earlier one (its SIGINT/SIGTERM) is over.
    Both executors call it first; on Dask the flag matters for workers in this process
    (an in-process cluster), whose `run_job` would otherwise return every row "stopped"."""
    _STOPPING.clear()


def stop_running(timeout_s: float = 5.0) -> None:
    """SIGTERM every run process still going (each stops its bench and finalises its recording),
    SIGKILL what has not ended after ``timeout_s``."""
    with _RUNNING_LOCK:
        _STOPPING.set()
        procs = list(_RUNNING)
    for p in procs:
        p.terminate()
    deadline = time.monotonic() + timeout_s
    for p in procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _row_base(job: Job, run_dir: Path) -> dict:
    row = {c: "" for c in COLUMNS}
    row.update(scenario=job.scenario, controller=job.controller, seed=job.seed, fault=job.fault or "-",
               run_dir=str(run_dir), passed=False, completed=False)
    return row


def _child(job_d: dict, run_dir: str, channel: str, processes: bool) -> None:
    """Spawned process: run, evaluate, write ``result.json`` (always, also on an exception)."""
    from hil_sim.campaign.expect import BASELINE, applies_to, evaluate, expectation_for
    from hil_sim.campaign.runs import RunError, run_bench
    from hil_sim.core.faults import FaultSpec

    job = Job.from_dict(job_d)
    out = Path(run_dir)
    row = _row_base(job, out)
    t0 = time.monotonic()
    try:
        spec = FaultSpec.parse(job.fault) if job.fault else None
        exp = expectation_for(spec, job.expect) if spec else BASELINE
        try:
            run = run_bench(job.scenario_path, out_dir=out, channel=channel, faults=[job.fault] if job.fault else [],
                            duration_s=job.duration_s, controller=job.controller, seed=job.seed,
                            processes=processes, **job.overrides)
        except RunError as exc:
            row.update(status="bad input", why=str(exc))
            return
        row["exit_code"] = run.exit_code
        if run.exit_code == EXIT_STOPPED:       # SIGINT/SIGTERM: not a result (--resume runs it again)
            row.update(status="stopped", why="the run was stopped by a signal")
            return
        s = run.summary
        if spec is not None and not applies_to(exp, _scenario_dict(out)):
            from dataclasses import replace

            exp = replace(exp, dtc="", dtc_node="", reaction=(),
                          note=f"not detectable on this manoeuvre ({exp.detectable_when}); " + exp.note)
        row.update(dtc_node=exp.dtc_node, limit_ms=exp.detect_within_ms if exp.dtc else "",
                   expectation=exp.source)
        if s.get("failure"):
            row.update(status="bench failed", why=str(s["failure"]).splitlines()[0])
        if not run.recording.is_file():
            row.update(status="crashed", why=row["why"] or "no recording")
            return
        res = evaluate(run, spec, exp)
        why = res.pop("why")
        row.update({k: v for k, v in res.items() if k in row})
        row["trace_sha256"] = run.trace_sha256
        if row["status"] == "bench failed" and spec is not None and spec.kind in ("kill", "restart") \
                and spec.target == "plant":
            row["status"] = "ok"            # the manoeuvre cannot finish without the plant: expected
        if row["status"]:
            row["passed"] = False
        else:
            row["status"] = "ok"
        row["why"] = "; ".join(([row["why"]] if row["why"] else []) + why)
    except Exception as exc:  # noqa: BLE001 - every failure of a run is a row, never lost
        row.update(status="crashed", passed=False,
                   why=f"{type(exc).__name__}: {exc}".splitlines()[0] + " | " +
                   traceback.format_exc().strip().splitlines()[-1])
    finally:
        row["wall_s"] = round(time.monotonic() - t0, 2)
        out.mkdir(parents=True, exist_ok=True)
        (out / (RESULT_FILE + ".tmp")).write_text(json.dumps({"row": row}, default=str) + "\n")
        os.replace(out / (RESULT_FILE + ".tmp"), out / RESULT_FILE)


def _scenario_dict(out: Path) -> dict | None:
    try:
        return json.loads((out / "scenario.json").read_text())
    except (OSError, ValueError):
        return None


def _stopped_row(job_d: dict, out: Path) -> dict:
    row = _row_base(Job.from_dict(job_d), out)
    row.update(status="stopped", passed=False, finished=False, why="the campaign was stopped")
    return row


def run_job(job_d: dict, run_dir: str, processes: bool = False, input_hash: str = "") -> dict:
    """One run in its own process; returns its row (a crash is a row saying so).

    An in-process run is forked from a warmed zygote of this process (`hil_sim.campaign.zygote`:
    the imports, DBC, tables and compiled plant paid once, one zygote for all workers) where fork
    is available;
    else, and for ``processes`` (the 5-process bench), a fresh interpreter runs it."""
    from hil_sim.campaign.zygote import POOL, fork_available

    out = Path(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / RESULT_FILE).unlink(missing_ok=True)
    channel = f"cmp-{uuid.uuid4().hex[:12]}"
    args = [job_d, str(out), channel, processes]
    log_path = out / "campaign-run.log"
    if _STOPPING.is_set():                  # no zygote warmed up for a run that will not start
        return _stopped_row(job_d, out)
    zygote = POOL.take() if not processes and fork_available() else None
    t0 = time.monotonic()
    with _RUNNING_LOCK:
        if _STOPPING.is_set():
            if zygote is not None:
                POOL.give(zygote)
            return _stopped_row(job_d, out)
        p = zygote.start_run(args, str(log_path)) if zygote is not None else None
        if p is None:
            if zygote is not None:          # it did not fork this run: a fresh interpreter runs it
                POOL.give(zygote)           # (a zygote that died is let go; one that lives serves others)
                zygote = None
            p = _fresh_interpreter(args, log_path)
        _RUNNING.add(p)
    try:
        exitcode = p.wait() if zygote is None else p.follow()
    finally:
        with _RUNNING_LOCK:
            _RUNNING.discard(p)
    if zygote is not None:
        if exitcode is None:                # the zygote died during the run
            POOL.discard(zygote)
        else:
            POOL.give(zygote)
    try:
        row = json.loads((out / RESULT_FILE).read_text())["row"]
    except (OSError, ValueError, KeyError):
        row = _row_base(Job.from_dict(job_d), out)
        if exitcode is None:
            why = "the campaign's fork server died during the run, which left no result"
        elif exitcode < 0:
            why = f"the run's process was killed by {_signal_name(-exitcode)} and left no result"
        else:
            why = f"the run's process ended with exit code {exitcode} and no result"
        row.update(status="crashed", passed=False, exit_code=exitcode, why=why,
                   wall_s=round(time.monotonic() - t0, 2))
    row["input_hash"] = input_hash
    row["finished"] = row.get("status") == "ok"     # a crash or bench failure runs again on --resume
    (out / RESULT_FILE).write_text(json.dumps({"row": row}, default=str) + "\n")
    return row


def _fresh_interpreter(args: list, log_path: Path) -> subprocess.Popen:
    """The run in a fresh interpreter (a subprocess, not multiprocessing: Dask's worker processes
    are daemonic and may not fork children of multiprocessing) that calls `_child`."""
    code = "import json, sys; from hil_sim.campaign.execute import _child; _child(*json.loads(sys.argv[1]))"
    with open(log_path, "wb") as log:
        return subprocess.Popen([sys.executable, "-c", code, json.dumps(args)], env=child_env(),
                                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)


def _signal_name(num: int) -> str:
    import signal

    try:
        return signal.Signals(num).name
    except ValueError:
        return f"signal {num}"


def failed_row(job: Job, run_dir: Path, why: str) -> dict:
    row = _row_base(job, run_dir)
    row.update(status="failed", why=why, finished=False)
    return row


# ------------------------------------------------------------------ executors
def run_local(tasks: list, jobs: int, on_done) -> None:
    """``tasks``: [(job, run_dir, processes, input_hash)]; ``on_done(job, row)`` per finished run."""
    _campaign_starts()
    pool = ThreadPoolExecutor(max_workers=max(1, jobs))
    try:
        futs = {pool.submit(run_job, j.to_dict(), str(d), proc, h): (j, d) for j, d, proc, h in tasks}
        for fut in as_completed(futs):
            job, d = futs[fut]
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001
                row = failed_row(job, d, f"{type(exc).__name__}: {exc}")
            on_done(job, row)
    except BaseException:
        # stopped (SIGINT/SIGTERM raise in this thread): start no further run, stop the running
        # ones; leaving the pool's `with` would have waited for every queued run
        pool.shutdown(wait=False, cancel_futures=True)
        stop_running()
        _close_zygotes()
        raise
    pool.shutdown(wait=True)
    _close_zygotes()


def _close_zygotes() -> None:
    from hil_sim.campaign.zygote import POOL

    POOL.close()


def connect_dask(scheduler: str | None, jobs: int):
    """A dask.distributed Client: on ``scheduler`` (tcp://HOST:PORT) or on a new loopback
    LocalCluster of ``jobs`` worker processes (one thread each). Raises `ExecutorError`."""
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError:
        raise ExecutorError("--executor dask needs dask and distributed: pip install 'eawd-hil-sim[cluster]'") from None
    # a worker that dies: its runs are retried once (then KilledWorker -> recorded as failed);
    # one run in flight per worker thread, so that a dying worker takes only its own run with it
    dask.config.set({"distributed.scheduler.allowed-failures": 1, "distributed.scheduler.worker-saturation": 1.0})
    if scheduler:
        if not scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")) or ":" not in scheduler[6:]:
            raise ExecutorError(f"--scheduler {scheduler!r}: expected tcp://HOST:PORT")
        try:
            return Client(scheduler, timeout="5s"), None
        except (OSError, TimeoutError) as exc:
            raise ExecutorError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc.__class__.__name__})") \
                from None
    cluster = LocalCluster(n_workers=max(1, jobs), threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, silence_logs=40)
    return Client(cluster), cluster


def run_dask(tasks: list, client, on_done, fn=None) -> None:
    """``fn``: the unit of work (default `run_job`, same arguments)."""
    from distributed import as_completed as dask_completed

    _campaign_starts()
    futs = {}
    for j, d, proc, h in tasks:
        f = client.submit(fn or run_job, j.to_dict(), str(d), proc, h, key=f"run-{j.key}-{uuid.uuid4().hex[:6]}",
                          pure=False, retries=1)
        futs[f] = (j, d)
    for fut in dask_completed(list(futs)):
        job, d = futs[fut]
        try:
            row = fut.result()
        except Exception as exc:  # noqa: BLE001 - KilledWorker after the retry, or a lost task
            row = failed_row(job, d, f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'worker lost'}")
        on_done(job, row)
