"""tools/trace_hash.py: the fingerprints a refactor is checked with. Two runs of one scenario give
the same hashes, another scenario other hashes (``--same`` exits 1), the CAN hash is the reader's
``trace_sha256``, and a missing or damaged file is one line and exit 2."""
from __future__ import annotations

import subprocess
import sys
import uuid

import pytest
from tools_testlib import REPO

from hil_sim.campaign.runs import run_bench
from hil_sim.recording import read_recording


def _hash(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "tools/trace_hash.py", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=120)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("th")
    paths = {}
    for name, scenario in (("a", "launch-high-mu"), ("b", "launch-high-mu"), ("c", "dlc-high-mu")):
        run_bench(scenario, out_dir=out / name, channel=f"th{uuid.uuid4().hex[:8]}", duration_s=0.4)
        paths[name] = str(out / name / "recording.mcap")
    return paths


def test_two_runs_of_one_scenario_have_the_same_hashes_and_the_reader_s_trace_hash(runs):
    out = _hash("--same", "--full", runs["a"], runs["b"])
    assert out.returncode == 0, out.stderr
    lines = [ln.split() for ln in out.stdout.splitlines()]
    assert len(lines) == 2 and lines[0][:3] == lines[1][:3], lines
    can, truth, n = lines[0][:3]
    assert len(can) == len(truth) == 64 and int(n) >= 40        # 0.4 s of truth records, one per 10 ms
    assert can == read_recording(runs["a"], trace_hash=True).trace_sha256


def test_another_scenario_differs_and_same_says_so(runs):
    out = _hash("--same", runs["a"], runs["c"])
    assert out.returncode == 1, (out.stdout, out.stderr)
    first, second = (ln.split() for ln in out.stdout.splitlines())
    assert first[0] != second[0] and first[1] != second[1] and len(first[0]) == 16
    assert out.stderr.strip().endswith("the recordings differ")


def test_a_missing_or_damaged_file_is_one_line_and_exit_2(tmp_path, runs):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(open(runs["a"], "rb").read()[:300])        # a truncated recording
    for path in (str(tmp_path / "missing.mcap"), str(bad)):
        out = _hash(runs["a"], path)
        assert out.returncode == 2, (path, out.stdout, out.stderr)
        err = [ln for ln in out.stderr.splitlines() if ln.strip()]
        assert len(err) == 1 and path in err[0] and "not a readable bench recording" in err[0], err
