"""The one metric registry: compute_metrics returns exactly its run metrics, and every table
(console, report, compare, scenario table) and the [pass] check take names and labels from it."""
from __future__ import annotations

import pytest

from hil_sim import metric_registry as reg
from hil_sim.metrics import METRIC_NAMES, check_pass, compute_metrics
from hil_sim.recording import read_recording


def test_compute_metrics_returns_exactly_the_registry(synthetic):
    m = compute_metrics(read_recording(synthetic))
    assert set(m) == set(reg.RUN) | {"completed_reason"}
    assert METRIC_NAMES == ("max_abs_beta_deg", "yaw_rate_mse", "max_abs_lateral_deviation_m", "max_slip_front",
                            "max_slip_rear", "mean_traction_force_n", "fx_tracking_rmse_n", "final_speed_kph",
                            "max_abs_ay_g", "cones_hit")              # docs/design.md §8: summary.json metrics


def test_registry_is_consistent():
    names = [m.name for m in reg.METRICS]
    assert len(names) == len(set(names))
    for view, selection in reg.VIEWS.items():
        assert set(selection) <= set(names), view
    for m in reg.METRICS:
        assert m.better in (reg.LOWER, reg.HIGHER, reg.NEITHER) and m.label and m.definition
        assert m.kind in ("number", "count", "bool") and m.source in ("run", "compare", "summary")
    assert reg.BY_NAME["max_abs_beta_deg"].title == "max |beta| [deg]"
    assert reg.fmt_value("max_abs_beta_deg", 3.43775) == "3.438" and reg.fmt_value("cones_hit", None) == "-"
    assert reg.fmt_value("completed", True) == "yes"


@pytest.mark.parametrize("key, expected", [
    ("max_abs_beta_deg", ("max_abs_beta_deg", "<=")), ("max_cones_hit", ("cones_hit", "<=")),
    ("min_mean_traction_force_n", ("mean_traction_force_n", ">=")), ("yaw_rate_mse", ("yaw_rate_mse", "<=")),
    ("completed", ("completed", "==")), ("path_end_reached", ("path_end_reached", "==")),
])
def test_criterion_resolution(key, expected):
    assert reg.criterion(key) == expected


def test_unknown_criterion_lists_valid_names():
    with pytest.raises(reg.CriterionError) as exc:
        reg.criterion("max_wobble")
    assert "yaw_rate_mse" in str(exc.value) and "completed / path_end_reached" in str(exc.value)


def test_check_pass_uses_the_same_resolution():
    ok, rows = check_pass({"cones_hit": 0, "completed": True, "max_abs_beta_deg": 2.0},
                          {"max_cones_hit": 0, "completed": True, "max_abs_beta_deg": 3.0, "max_wobble": 1.0})
    assert not ok
    got = {r["criterion"]: (r["metric"], r["op"], r["ok"]) for r in rows}
    assert got["max_cones_hit"] == ("cones_hit", "<=", True)
    assert got["max_abs_beta_deg"] == ("max_abs_beta_deg", "<=", True)
    assert got["max_wobble"][2] is False


def test_tables_read_the_registry(tmp_path):
    from hil_sim import compare, report, report_console

    assert [m.name for m in report_console.KEY_METRICS] == list(reg.VIEWS["console"])
    assert [m.name for m in report.ROWS] == list(reg.RUN)
    assert [m.name for m in compare.COLUMNS] == list(reg.VIEWS["compare"])
    compare.write_tables(tmp_path, ["dlc-high-mu"], ["wosa"], {("dlc-high-mu", "wosa"): {"yaw_rate_mse": 2e-4}}, 1.0)
    md = (tmp_path / "compare.md").read_text()
    assert reg.BY_NAME["yaw_rate_mse"].title in md and "0.0002" in md
