"""hil-sim campaign: bad matrices exit 2 with one line naming the key; --dry-run lists the runs."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil_sim.core.dbc import scenarios_dir

SHIPPED = scenarios_dir() / "campaigns" / "fault-matrix.toml"
KINDS = ("drop", "delay", "corrupt", "freeze", "stale", "babble", "busoff", "kill", "restart", "stuck", "bias",
         "noise", "derate", "trip")


def campaign(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hil_sim", "campaign", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "m.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, needle", [
    ('scenarios = ["launch-low-mu"]\nbogus = 1\n[[fault]]\nspec = "drop:APP_Pedal@1"\n', "unknown key 'bogus'"),
    ('scenarios = ["nope"]\n[[fault]]\nspec = "drop:APP_Pedal@1"\n', "scenarios: nope"),
    ('scenarios = ["launch-low-mu"]\n[[fault]]\nspec = "drop:NoSuchMessage@1"\n', "fault[0]: spec"),
    ('scenarios = ["launch-low-mu"]\n[[fault]]\nspec = "drop:APP_Pedal@1"\nwhen = 2\n', "fault[0]: unknown key 'when'"),
    ('scenarios = []\n[[fault]]\nspec = "drop:APP_Pedal@1"\n', "empty product"),
    ('scenarios = ["launch-low-mu"]\n', "empty product"),
    ('scenarios = ["launch-low-mu"]\nseeds = []\nbaseline = true\n', "empty product"),
    ('scenarios = ["launch-low-mu"]\ncontrollers = ["pid"]\nbaseline = true\n', "controllers: unknown controller 'pid'"),
    ('scenarios = ["launch-low-mu"]\n[[fault]]\nspec = "drop:APP_Pedal@1"\nexpect = { dtcs = "U0100" }\n',
     "fault[0]: expect: unknown key 'dtcs'"),
    ('scenarios = "launch-low-mu"\nbaseline = true\n', "scenarios: expected a list"),
    ('scenarios = ["launch-low-mu"]\nbaseline = true\noverrides = { sensor_noise = true }\n',
     "overrides: unknown key 'sensor_noise'"),
    ('scenarios = ["launch-low-mu"]\nbaseline = true\noverrides = { mu = "wet" }\n', "overrides: "),
])
def test_bad_matrix_exits_2_with_one_line(tmp_path, text, needle):
    r = campaign(write(tmp_path, text), "--out", tmp_path / "out")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert not (tmp_path / "out" / "campaign.csv").exists()


def test_dry_run_lists_runs_with_scenario_seed_and_dash(tmp_path):
    m = write(tmp_path, 'scenarios = ["launch-low-mu", "dlc-low-mu"]\ncontrollers = ["wosa", "smc"]\nbaseline = true\n'
                        '[[fault]]\nspec = "drop:APP_Pedal@1"\n')
    r = campaign(m, "--dry-run")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 2 * 2 * 2
    assert lines[0] == "launch-low-mu wosa 1 -"            # the scenario's own seed (1)
    assert lines[3] == "launch-low-mu smc 1 drop:APP_Pedal@1"
    r = campaign(write(tmp_path, 'scenarios = ["launch-low-mu"]\nseeds = [4, 5]\nbaseline = true\n'), "--dry-run")
    assert r.stdout.splitlines() == ["launch-low-mu wosa 4 -", "launch-low-mu wosa 5 -"]
    r = campaign(write(tmp_path, 'scenarios = ["launch-low-mu"]\nseeds = [4]\nbaseline = true\n'
                                 'overrides = { noise = true, mu = 0.5 }\n'), "--dry-run")
    assert r.stdout.splitlines() == ["launch-low-mu wosa 4 - mu=0.5 noise=true"]


def test_shipped_matrix_covers_every_kind_on_three_manoeuvres():
    r = campaign(SHIPPED, "--dry-run")
    assert r.returncode == 0, r.stderr
    rows = [ln.split(" ", 3) for ln in r.stdout.splitlines()]
    faults = {f for *_, f in rows if f != "-"}
    assert len(faults) >= 25
    assert {f.split(":")[0] for f in faults} == set(KINDS)
    assert {s for s, *_ in rows} == {"launch-low-mu", "dlc-low-mu", "iso3888-1"}
    assert len(rows) == 3 * (len(faults) + 1)


def test_every_shipped_fault_has_a_reaction_row():
    from ecu.common.fault_reactions import match
    from hil_sim.campaign.matrix import load_matrix
    from hil_sim.core.faults import FaultSpec

    for job in load_matrix(SHIPPED).jobs:
        if job.fault:
            assert match(FaultSpec.parse(job.fault)) is not None, job.fault


def test_unreachable_scheduler_exits_2(tmp_path):
    m = write(tmp_path, 'scenarios = ["launch-low-mu"]\nbaseline = true\n')
    r = campaign(m, "--out", tmp_path / "o", "--executor", "dask", "--scheduler", "tcp://127.0.0.1:9")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot reach the Dask scheduler" in lines[0], r.stderr


def test_a_stopped_local_campaign_starts_no_further_run_and_stops_the_running_ones(monkeypatch):
    """SIGINT/SIGTERM raise in the thread that collects the rows: the queued runs are cancelled
    and the running run processes terminated (leaving the thread pool used to wait for all)."""
    import subprocess
    import threading

    from hil_sim.campaign import execute

    started, procs = [], []

    def fake_run_job(job_d, run_dir, processes=False, input_hash=""):
        started.append(run_dir)
        if len(started) == 1:
            return {"status": "ok"}
        p = subprocess.Popen(["sleep", "60"])
        procs.append(p)
        with execute._RUNNING_LOCK:
            execute._RUNNING.add(p)
        p.wait()
        with execute._RUNNING_LOCK:
            execute._RUNNING.discard(p)
        return {"status": "stopped"}

    class Stop(BaseException):
        pass

    def on_done(job, row):
        while not procs:                      # the second run is under way
            threading.Event().wait(0.01)
        raise Stop()

    monkeypatch.setattr(execute, "run_job", fake_run_job)
    monkeypatch.setattr(execute, "_STOPPING", threading.Event())    # the stop stays in this test
    job = type("J", (), {"to_dict": lambda self: {}})()
    with pytest.raises(Stop):
        execute.run_local([(job, f"d{i}", False, "") for i in range(10)], 2, on_done)
    assert procs[0].wait(10) is not None                # terminated, not left running
    assert len(started) <= 3                            # the queue was cancelled
    assert execute._STOPPING.is_set()


def _stand_in_run(args, log_path):
    """`execute._fresh_interpreter` without a bench: the run's process writes an ok row."""
    import subprocess

    out = Path(args[1])
    (out / "result.json").write_text(json.dumps({"row": {"status": "ok", "passed": True, "run_dir": str(out)}}))
    return subprocess.Popen(["true"])


def test_a_campaign_after_a_stopped_one_runs_local_and_on_an_in_process_dask(monkeypatch, tmp_path):
    """A campaign run through the Python API after a stopped one (`stop_running`, as its SIGINT
    does) runs every run: the stop flag is reset when a campaign starts, for the local executor
    and for Dask workers in this process (before, their `run_job` returned "stopped" rows)."""
    import threading

    from distributed import Client

    from hil_sim.campaign import execute
    from hil_sim.campaign.matrix import Job
    from hil_sim.scenario import resolve_scenario_path

    monkeypatch.setattr(execute, "_STOPPING", threading.Event())
    monkeypatch.setattr(execute, "_fresh_interpreter", _stand_in_run)
    path = str(resolve_scenario_path("launch-high-mu"))
    jobs = [Job(i, "launch-high-mu", path, "wosa", i + 1, "", 1.0) for i in range(3)]

    def campaign(executor, where):
        rows = {}
        tasks = [(j, tmp_path / where / j.key, True, "") for j in jobs]     # processes: no zygote
        execute.stop_running()                          # the campaign before this one was stopped
        assert execute._STOPPING.is_set()
        executor(tasks, lambda job, row: rows.__setitem__(job.index, row))
        return [rows[j.index]["status"] for j in jobs]

    assert campaign(lambda tasks, done: execute.run_local(tasks, 2, done), "local") == ["ok"] * 3
    client = Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None)
    try:
        assert campaign(lambda tasks, done: execute.run_dask(tasks, client, done), "dask") == ["ok"] * 3
    finally:
        client.close()
