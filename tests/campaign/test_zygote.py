"""The campaign's fork server (hil_sim/campaign/zygote.py): runs forked from one warmed zygote
give the rows of fresh-interpreter runs, a killed run is one 'crashed' row and the zygote serves
the next, a stopped campaign stops its forked runs, and closing the pool ends the zygotes."""
from __future__ import annotations

import os
import signal
import threading

import pytest

from hil_sim.campaign import execute
from hil_sim.campaign.matrix import Job
from hil_sim.campaign.runs import trace_sha256
from hil_sim.campaign.zygote import POOL, ForkedRun, fork_available

pytestmark = pytest.mark.skipif(not fork_available(), reason="no os.fork here")

SAME = ("scenario", "controller", "seed", "fault", "detected", "detection_ms", "dtc", "reaction_ok", "completed",
        "max_abs_beta_deg", "max_abs_lateral_deviation_m", "passed", "trace_sha256", "dtc_node", "limit_ms",
        "within_limit", "safe_state", "safe_ok", "expectation", "status", "exit_code", "why")


@pytest.fixture(autouse=True)
def _not_stopping():
    """A campaign stopped earlier in this process (test_matrix_input) leaves its stop flag set."""
    execute._STOPPING.clear()
    yield
    execute._STOPPING.clear()


def _job(index: int, fault: str = "drop:VCU_AxleReq_F@0.5", duration_s: float = 1.0) -> dict:
    from hil_sim.scenario import resolve_scenario_path

    return Job(index, "launch-high-mu", str(resolve_scenario_path("launch-high-mu")), "wosa", 1, fault,
               duration_s).to_dict()


def _forked_run(timeout_s: float = 120.0) -> ForkedRun:
    """The forked run under way in another thread (its zygote has reported the child's pid)."""
    done = threading.Event()
    while not done.wait(0.01):
        with execute._RUNNING_LOCK:
            runs = [p for p in execute._RUNNING if isinstance(p, ForkedRun) and p.pid]
        if runs:
            return runs[0]
        timeout_s -= 0.01
        assert timeout_s > 0, "no forked run started"


def test_runs_through_the_zygote_give_the_fresh_interpreter_row(tmp_path, monkeypatch):
    a = execute.run_job(_job(0), str(tmp_path / "a"))
    assert a["status"] == "ok", a
    zygote = POOL.current
    b = execute.run_job(_job(0), str(tmp_path / "b"))
    assert POOL.current is zygote                       # the same zygote served both
    monkeypatch.setenv("HILSIM_CAMPAIGN_FORK", "0")
    assert not fork_available()
    fresh = execute.run_job(_job(0), str(tmp_path / "fresh"))
    assert fresh["status"] == "ok" and fresh["passed"] is True and fresh["dtc"] == "U0100", fresh
    for row in (a, b):
        assert {k: row[k] for k in SAME} == {k: fresh[k] for k in SAME}
    # the hash the run computed while its summary read the recording is the file's
    assert fresh["trace_sha256"] == trace_sha256(tmp_path / "a" / "recording.mcap")
    assert "forked" in (tmp_path / "a" / "campaign-run.log").read_text()


def test_a_killed_run_is_a_crashed_row_and_the_zygote_serves_the_next(tmp_path):
    rows = {}
    t = threading.Thread(target=lambda: rows.update(k=execute.run_job(_job(0, duration_s=3.0), str(tmp_path / "k"))))
    t.start()
    run = _forked_run()
    zygote = run.zygote
    os.kill(run.pid, signal.SIGKILL)
    t.join(120)
    row = rows["k"]
    assert row["status"] == "crashed" and row["passed"] is False and "SIGKILL" in row["why"], row
    assert zygote.alive()
    nxt = execute.run_job(_job(1, fault=""), str(tmp_path / "n"))
    assert nxt["status"] == "ok" and nxt["passed"] is True, nxt
    assert POOL.current is zygote


def test_concurrent_runs_fork_from_one_zygote(tmp_path):
    """Two workers' runs at once: one zygote (warmed once) forks both, each its own process
    with its own row; the killed one is a crashed row and the other finishes."""
    import re

    rows: dict = {}
    threads = [threading.Thread(target=lambda k=k, d=d: rows.update({k: execute.run_job(_job(k, duration_s=d),
                                                                                       str(tmp_path / str(k)))}))
               for k, d in ((0, 1.0), (1, 120.0))]
    for t in threads:
        t.start()
    threads[0].join(120)
    run = _forked_run()                      # the long one, still going
    os.kill(run.pid, signal.SIGKILL)
    threads[1].join(120)
    assert rows[0]["status"] == "ok" and rows[0]["passed"] is True, rows[0]
    assert rows[1]["status"] == "crashed" and "SIGKILL" in rows[1]["why"], rows[1]
    servers = {re.search(r"fork server \(pid (\d+)\)", (tmp_path / str(k) / "campaign-run.log").read_text()).group(1)
               for k in (0, 1)}
    assert len(servers) == 1 and POOL.current is not None and POOL.current.alive()
    assert servers == {str(POOL.current.proc.pid)}


def test_stop_running_stops_a_forked_run_and_closing_the_pool_ends_the_zygotes(tmp_path):
    rows = {}
    t = threading.Thread(target=lambda: rows.update(s=execute.run_job(_job(0, duration_s=30.0), str(tmp_path / "s"))))
    t.start()
    run = _forked_run()
    try:
        execute.stop_running(timeout_s=20.0)
        t.join(60)
        assert not t.is_alive()
        assert run.returncode is not None and rows["s"]["passed"] is False
        assert rows["s"]["status"] in ("stopped", "crashed") and rows["s"]["finished"] is False, rows["s"]
    finally:
        execute._STOPPING.clear()
    zygote = POOL.current
    assert zygote is not None and zygote.alive()
    POOL.close()
    assert not zygote.alive() and POOL.current is None


_PREPARE = """
import sys, time
from hil_sim.campaign.command import _prepare_in_background
from hil_sim.campaign.zygote import POOL
assert "matplotlib.pyplot" not in sys.modules
_prepare_in_background(fork_runs={fork_runs})
deadline = time.monotonic() + 240
def ready():
    plotting = "matplotlib.pyplot" in sys.modules
    return plotting and ({fork_runs} is False or (POOL.current is not None and POOL.current.alive()))
while not ready() and time.monotonic() < deadline:
    time.sleep(0.05)
time.sleep(0.5 if {fork_runs} is False else 0.0)       # a fork server would have been asked for by now
z = POOL.current
print("plotting", "matplotlib.pyplot" in sys.modules, "zygote", z is not None and z.alive())
POOL.close()
"""


@pytest.mark.parametrize("fork_runs", [True, False])
def test_the_campaign_prepares_its_fork_server_and_plotting_while_it_sets_up(fork_runs):
    """`_prepare_in_background`: the fork server warms and the heat map's plotting library loads
    without any run asking for them (and no fork server when the runs do not fork)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _PREPARE.format(fork_runs=fork_runs)], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["plotting", "True", "zygote", str(fork_runs)], out.stdout


def test_the_campaign_starts_its_fork_server_before_it_reads_the_matrix_and_kills_it_on_bad_input(
        tmp_path, monkeypatch):
    """A local in-process campaign starts its fork server warming before it reads the matrix (the
    reading is then beside the warm-up, not before it); a matrix that does not read leaves no
    fork server behind (killed while it warms, not waited for)."""
    import argparse

    from hil_sim.campaign import command, matrix
    from hil_sim.core.exitcodes import EXIT_BAD_INPUT

    POOL.close()
    seen = []

    def bad_matrix(path):
        seen.append(POOL.current)
        raise matrix.MatrixError(f"{path}: not a matrix")

    monkeypatch.setattr(matrix, "load_matrix", bad_matrix)
    args = argparse.Namespace(matrix="m.toml", out=str(tmp_path / "c"), jobs=2, executor="local", scheduler=None,
                              dry_run=False, resume=False, processes=False, quiet=True)
    assert command.run(args) == EXIT_BAD_INPUT
    zygote = seen[0]
    assert zygote is not None and not zygote.ready      # warming while the matrix was read
    assert not zygote.alive() and POOL.current is None
    assert zygote.proc.returncode == -signal.SIGKILL    # killed, not waited for until warm
    args.processes = True                               # no fork server for --processes
    seen.clear()
    assert command.run(args) == EXIT_BAD_INPUT and seen == [None]


def test_a_prestarted_fork_server_serves_runs_and_exits_cleanly_at_the_end(tmp_path):
    POOL.close()
    POOL.prestart()
    zygote = POOL.current
    assert zygote is not None and not zygote.ready
    row = execute.run_job(_job(0), str(tmp_path / "a"))
    assert row["status"] == "ok" and POOL.current is zygote and zygote.ready, row
    POOL.close()
    assert zygote.proc.returncode == 0 and POOL.current is None


def test_the_fork_servers_warm_up_leaves_its_forks_no_calibration_or_uds_table_to_parse(monkeypatch):
    """After `warm` (what the fork server does before it forks) the nodes' start-up reads of the
    shipped calibration and UDS tables parse nothing (the same bytes were parsed in the warm-up),
    and the VCU's compiled observer step is checked already for the shipped calibration."""
    import tomllib

    from ecu.common.uds.tables import load_uds_tables
    from ecu.control.calibration import load_calibration
    from hil_sim.campaign.zygote import warm
    from hil_sim.core import config

    warm()

    def no_parse(_s):
        raise AssertionError("parsed again after the warm-up")

    monkeypatch.setattr(config.tomllib, "loads", no_parse)
    assert load_calibration().source.endswith("calibration.toml")
    assert load_uds_tables().vin
    assert tomllib.loads is no_parse
    from ecu.control import coo_fx_compiled
    from plant.model.fast import compiled_default

    # the warm-up's rule (zygote._warm_node_start_up): the plant's compiled path on, the forks'
    # in-process benches declare themselves numba hosts, so the VCU's compiled step is checked too
    if compiled_default():
        assert any(coo_fx_compiled._CHECKED.values())
