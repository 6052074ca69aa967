"""Campaign seeds: a seed is the sensor-noise seed, so without noise every seed is the same run.
The matrix's ``overrides`` (scenario overrides of every run) turn the noise on; the shipped
throughput campaign does, so its 25 seeds per manoeuvre are 25 different runs."""
from __future__ import annotations

import json
import tomllib
from pathlib import Path

from hil_sim.campaign.execute import RESULT_FILE, _child
from hil_sim.campaign.matrix import load_matrix, parse_matrix
from hil_sim.core.dbc import scenarios_dir

THROUGHPUT = scenarios_dir() / "campaigns" / "throughput-100.toml"


def test_the_throughput_campaign_runs_every_seed_with_sensor_noise():
    m = load_matrix(THROUGHPUT)
    assert len(m.jobs) == 100 and {j.seed for j in m.jobs} == set(range(1, 26))
    assert all(j.overrides == {"noise": True} and j.fault == "" for j in m.jobs)


def _trace(job, out: Path) -> str:
    """One campaign run in this process (the run's own function, in-process bench, virtual clock)."""
    _child(job.to_dict(), str(out), f"seeds-{out.name}", False)
    row = json.loads((out / RESULT_FILE).read_text())["row"]
    assert row["status"] == "ok" and len(row["trace_sha256"]) == 64, row
    return row["trace_sha256"]


def test_with_noise_two_seeds_differ_and_one_seed_repeats(tmp_path):
    text = 'scenarios = ["launch-high-mu"]\nseeds = [1, 2, 1]\nduration_s = 0.5\nbaseline = true\n'
    noisy = parse_matrix(tomllib.loads(text + "overrides = { noise = true }\n"), tmp_path / "n.toml")
    h1, h2, h1_again = (_trace(j, tmp_path / f"noise-{j.index}") for j in noisy.jobs)
    assert h1 != h2                 # each seed its own sensor noise: a different trace
    assert h1 == h1_again           # the same seed: the same run
    quiet = parse_matrix(tomllib.loads(text), tmp_path / "q.toml")
    q1, q2 = (_trace(j, tmp_path / f"quiet-{j.index}") for j in quiet.jobs[:2])
    assert q1 == q2 != h1           # without noise the seed changes nothing (what the matrix had)
