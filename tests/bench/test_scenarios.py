"""Every shipped scenario on the real 5-process bench (virtual clock, full length), held to
its own `[pass]` criteria and to the headline figures in ``docs/results.toml``.

The comparison runs (the other controllers on the two double lane changes, the README's
controller table) are held to the file as well; their exit code is the one their recorded
`passed` says (NLMPC does not keep dlc-low-mu within its 1.5 m). The runs go two at a time,
each on its own channel. After a deliberate change of behaviour, regenerate the file and the
README tables with ``python tools/scenario_table.py --write``.
"""
from __future__ import annotations

import pytest

from hil_sim.scenario import list_scenarios
from tools.scenario_table import all_runs, differences, headline, load_results, run_all, run_key

RUNS = all_runs()
KEYS = [run_key(*r) for r in RUNS]
SHIPPED = set(list_scenarios())


@pytest.fixture(scope="module")
def results():
    return load_results()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return run_all(RUNS, tmp_path_factory.mktemp("scenarios"), jobs=2)


def test_the_results_file_holds_exactly_the_runs(results):
    _, expected = results
    assert sorted(expected) == sorted(KEYS)
    assert SHIPPED <= set(expected)


@pytest.mark.slow
@pytest.mark.parametrize("key", KEYS)
def test_run_passes_and_gives_the_recorded_figures(runs, results, key):
    tolerances, expected = results
    rc, summary, stderr = runs[key]
    assert summary, f"{key}: no summary (exit {rc}): {stderr}"
    if key in SHIPPED:
        assert rc == 0, f"{key} fails its [pass] criteria (exit {rc}): {stderr}"
    else:
        assert rc == (0 if expected[key]["passed"] else 1), stderr
    assert summary["clock"] == "virtual" and summary["completed"] is not None
    assert differences(headline(summary), expected[key], tolerances) == []


@pytest.mark.slow
def test_torque_vectoring_halves_the_yaw_rate_error_on_the_bench(runs):
    """Issue 5: dlc-high-mu with TV (WOSA) at most half the yaw-rate MSE (7.1) of the TV-off run,
    peak side slip at most 3 deg (tests/control/test_lat_chain.py points here)."""
    on, off = runs["dlc-high-mu"][1], runs["dlc-high-mu-tv-off"][1]
    assert on["controller"] == off["controller"] == "wosa"
    assert on["yaw_rate_mse"] <= 0.5 * off["yaw_rate_mse"]
    assert on["max_abs_beta_deg"] <= 3.0
