"""A Dask worker that dies under a run: the run is retried once, then recorded as failed
(a row, never lost). Known limit: on a one-worker cluster the scheduler also counts the
death against a run queued on that worker, so this test checks only the dying run's row."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import cloudpickle
import pytest

from hil_sim.campaign.execute import connect_dask, run_dask
from hil_sim.campaign.matrix import Job


def _die_or_answer(job_d, run_dir, processes, input_hash):
    """The worker process dies (as under the OOM killer) for job 0; job 1 answers."""
    attempts = Path(run_dir) / "attempts"
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    with open(attempts, "a") as f:
        f.write("x")
    if job_d["index"] == 0:
        os._exit(137)
    return {"scenario": job_d["scenario"], "passed": True, "status": "ok"}


@pytest.mark.slow
def test_worker_death_is_retried_once_then_failed(tmp_path):
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    client, cluster = connect_dask(None, 1)
    try:
        jobs = [Job(i, "launch-low-mu", "launch-low-mu.toml", "wosa", 1, "", 1.0) for i in range(2)]
        tasks = [(j, tmp_path / f"r{j.index}", False, "") for j in jobs]
        rows = {}
        run_dask(tasks, client, lambda job, row: rows.__setitem__(job.index, row), fn=_die_or_answer)
    finally:
        client.close()
        cluster.close()
    assert set(rows) == {0, 1}                                           # every run has its row
    assert rows[0]["status"] == "failed" and rows[0]["passed"] is False
    assert "KilledWorker" in rows[0]["why"]
    assert (tmp_path / "r0" / "attempts").read_text() == "xx"          # the first try and one retry
