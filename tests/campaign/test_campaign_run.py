"""hil-sim campaign on real (short) runs: outputs, exit status, resume, local == Dask traces."""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

COLUMNS = ["scenario", "controller", "seed", "fault", "detected", "detection_ms", "dtc", "reaction_ok", "completed",
           "max_abs_beta_deg", "max_abs_lateral_deviation_m", "passed", "trace_sha256", "run_dir"]

MATRIX = """
name = "mini"
scenarios = ["launch-high-mu"]
duration_s = 1.5
baseline = true
[[fault]]
spec = "drop:VCU_AxleReq_F@1.0"
"""


def campaign(*args):
    return subprocess.run([sys.executable, "-m", "hil_sim", "campaign", *map(str, args), "--quiet"],
                          capture_output=True, text=True, timeout=900)


def rows(out: Path) -> list[dict]:
    with open(out / "campaign.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_local_campaign_outputs_resume_and_dask_gives_the_same_traces(tmp_path):
    m = tmp_path / "mini.toml"
    m.write_text(MATRIX)
    out = tmp_path / "local"
    r = campaign(m, "--out", out, "--jobs", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    got = rows(out)
    assert list(got[0])[:len(COLUMNS)] == COLUMNS
    assert [(g["fault"], g["passed"], g["completed"]) for g in got] == \
        [("-", "True", "True"), ("drop:VCU_AxleReq_F@1.0", "True", "True")]
    drop = got[1]
    assert drop["dtc"] == "U0100" and drop["detected"] == "True"
    assert 0 < float(drop["detection_ms"]) <= 40
    assert len(drop["trace_sha256"]) == 64 and drop["trace_sha256"] != got[0]["trace_sha256"]
    assert Path(drop["run_dir"], "recording.mcap").is_file()
    assert (out / "heatmap.png").stat().st_size > 1000
    assert "| launch-high-mu |" in (out / "campaign.md").read_text()

    # --resume: nothing changed -> nothing runs again (the result files are left as they were)
    stamps = [Path(g["run_dir"], "result.json").stat().st_mtime_ns for g in got]
    r = campaign(m, "--out", out, "--resume")
    assert r.returncode == 0, r.stderr
    assert [Path(g["run_dir"], "result.json").stat().st_mtime_ns for g in got] == stamps
    # a changed matrix row runs again (the baseline is unchanged and is skipped)
    m.write_text(MATRIX.replace('"drop:VCU_AxleReq_F@1.0"', '"drop:VCU_AxleReq_F@1.0"\n'
                                'expect = { detect_within_ms = 0.001 }'))
    r = campaign(m, "--out", out, "--resume")
    assert r.returncode == 1, r.stderr                 # the tightened expectation fails
    again = rows(out)
    assert Path(again[0]["run_dir"], "result.json").stat().st_mtime_ns == stamps[0]
    assert again[1]["passed"] == "False" and "within 0.001 ms" in json.loads(
        Path(again[1]["run_dir"], "result.json").read_text())["row"]["why"]
    assert again[1]["trace_sha256"] == drop["trace_sha256"]

    m.write_text(MATRIX)
    dout = tmp_path / "dask"
    r = campaign(m, "--out", dout, "--executor", "dask", "--jobs", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    assert [g["trace_sha256"] for g in rows(dout)] == [g["trace_sha256"] for g in got]


def test_a_run_that_cannot_start_is_a_row_and_the_others_go_on(tmp_path):
    from hil_sim.campaign.execute import run_job
    from hil_sim.campaign.matrix import Job

    job = Job(0, "gone", str(tmp_path / "gone.toml"), "wosa", 1, "drop:APP_Pedal@1.0", 1.0)
    row = run_job(job.to_dict(), str(tmp_path / "r0"))
    assert row["status"] == "bad input" and row["passed"] is False and "gone.toml" in row["why"]
    assert json.loads((tmp_path / "r0" / "result.json").read_text())["row"]["status"] == "bad input"


def test_a_campaign_reports_whether_each_run_met_its_scenarios_pass_criteria(tmp_path):
    """The campaign's outcome is the fault expectation's (a clean run: no DTC, completed); the
    scenario's own [pass] criteria are a column and a count beside it: a seed sweep reads them."""
    m = tmp_path / "criteria.toml"
    m.write_text('name = "criteria"\nscenarios = ["launch-high-mu", "launch-low-mu"]\nduration_s = 1.5\n'
                 'overrides = { slip_control = false }\nbaseline = true\n')
    out = tmp_path / "out"
    r = campaign(m, "--out", out, "--jobs", "2")
    assert r.returncode == 0, r.stdout + r.stderr        # both clean runs meet the expectation
    got = {g["scenario"]: g for g in rows(out)}
    for g in got.values():
        summary = json.loads(Path(g["run_dir"], "summary.json").read_text())
        assert g["criteria_ok"] == str(summary["passed"])
    assert (got["launch-high-mu"]["criteria_ok"], got["launch-low-mu"]["criteria_ok"]) == ("True", "False")
    assert "2 passed, 0 not; 1 met their scenario's [pass] criteria" in r.stdout
    assert "1 met their scenario's [pass] criteria" in (out / "campaign.md").read_text()
