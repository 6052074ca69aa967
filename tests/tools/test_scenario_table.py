"""tools/scenario_table.py: the results file and the README tables generated from it."""
from __future__ import annotations

import pytest

from tools.scenario_table import (HEADLINE, README_PATH, TOLERANCES, ResultsError, differences,
                                  dump_results, load_results, render_readme)


def test_readme_results_tables_are_the_ones_the_results_file_gives():
    _, results = load_results()
    text = README_PATH.read_text()
    assert render_readme(text, results) == text, \
        "README results tables drifted from docs/results.toml: run python tools/scenario_table.py --readme"


def test_a_changed_figure_changes_the_readme():
    _, results = load_results()
    text = README_PATH.read_text()
    changed = {k: dict(v) for k, v in results.items()}
    changed["dlc-high-mu"]["max_abs_beta_deg"] = 9.87
    assert "9.87°" in render_readme(text, changed) and "9.87°" not in text
    with pytest.raises(ResultsError, match="no results block"):
        render_readme("no tables here", results)


def test_the_file_round_trips_and_states_its_tolerances(tmp_path):
    tol, results = load_results()
    assert set(tol) == set(TOLERANCES) and all(set(t) == {"rel", "abs"} for t in tol.values())
    p = tmp_path / "r.toml"
    p.write_text(dump_results(results))
    assert load_results(p) == (tol, results)
    p.write_text('[runs.x]\nwhat = 1\n')
    with pytest.raises(ResultsError, match="unknown figures"):
        load_results(p)
    with pytest.raises(ResultsError, match="no results file"):
        load_results(tmp_path / "none.toml")


def test_differences_name_what_is_out_of_tolerance():
    want = {k: None for k in HEADLINE} | {"passed": True, "completed": True, "max_abs_beta_deg": 2.40,
                                         "yaw_rate_mse": 3.18e-4, "cones_hit": 0}
    assert differences(dict(want), want, TOLERANCES) == []
    near = dict(want, max_abs_beta_deg=2.40 + 0.1 + 0.05 * 2.40 - 1e-9)      # just inside abs + rel
    assert differences(near, want, TOLERANCES) == []
    got = dict(want, max_abs_beta_deg=2.80, cones_hit=1, passed=False, final_speed_kph=120.0)
    out = differences(got, want, TOLERANCES)
    assert [d.split(":")[0] for d in out] == ["passed", "final_speed_kph", "max_abs_beta_deg", "cones_hit"]
