"""Metrics and pass checks against synthetic recordings with known answers."""
from __future__ import annotations

import math

import pytest

import numpy as np

from hil_sim import scenario
from hil_sim.metrics import METRIC_NAMES, check_pass, compute_metrics, settled_mask
from hil_sim.recording import read_recording

from recsynth import SCENARIO_PATH, write_synthetic


def test_known_answers(synthetic):
    m = compute_metrics(read_recording(synthetic))
    assert set(METRIC_NAMES) <= set(m)
    assert m["max_abs_beta_deg"] == pytest.approx(math.degrees(0.06))      # spike after done ignored
    assert m["yaw_rate_mse"] == pytest.approx(1e-4, rel=1e-6)               # (7.1), 0.01 rad/s error
    assert m["max_abs_lateral_deviation_m"] == pytest.approx(1.0)
    assert m["max_slip_front"] == pytest.approx(0.45)                       # 3.0 at 0.2 s ignored
    assert m["max_slip_front_all"] == pytest.approx(3.0)
    assert m["max_slip_rear"] == pytest.approx(0.8)                         # |negative slip|
    assert m["mean_traction_force_n"] == pytest.approx(1000.0)
    # from the first press (1.0 s) to done (4.0 s): 100 frames 100 N off, then 50 frames
    # after the release with the target still at 1100 N and no force
    assert m["fx_tracking_rmse_n"] == pytest.approx(math.sqrt((100 * 100.0**2 + 50 * 1100.0**2) / 150))
    # the target is 1100 N from the first frame on: every frame of the window is settled
    assert m["fx_tracking_steady_rmse_n"] == pytest.approx(m["fx_tracking_rmse_n"])
    assert m["final_speed_kph"] == pytest.approx(72.0)                      # at done, not after
    assert m["max_abs_ay_g"] == pytest.approx(0.5)
    assert m["cones_hit"] is None
    assert m["max_abs_vy_m_s"] == pytest.approx(0.7)
    assert m["max_abs_alpha_front_deg"] == pytest.approx(4.0)
    assert m["max_abs_alpha_rear_deg"] == pytest.approx(2.5)
    assert m["max_abs_mz_nm"] == pytest.approx(500.0)
    assert m["mz_total_variation_per_s"] == pytest.approx(199 * 1000.0 / 3.98)
    assert m["peak_fx_target_n"] == pytest.approx(1100.0)
    assert m["vcu_step_p99_ms"] is None
    assert m["completed"] is True and m["completed_reason"] == "ok"


def test_not_applicable_metrics_are_null(tmp_path):
    scen = {**SCENARIO_PATH, "driver": {"longitudinal": {"mode": "speed", "speed_kph": 72},
                                        "lateral": {"mode": "steer", "points": [[0, 0]]}}}
    p = write_synthetic(tmp_path / "s.mcap", scenario=scen, path_scenario=False, cones=2)
    m = compute_metrics(read_recording(p))
    assert m["max_abs_lateral_deviation_m"] is None
    assert m["mean_traction_force_n"] is None and m["fx_tracking_rmse_n"] is None
    assert m["cones_hit"] is None                  # not a cone course: the plant's 0/2 means nothing
    assert m["completed"] is True                  # no path: the 2.5 m rule does not apply


def test_cones_on_cone_course(tmp_path):
    scen = {**SCENARIO_PATH, "driver": {"longitudinal": {"mode": "speed", "speed_kph": 80},
                                        "lateral": {"mode": "path", "path": "iso3888-1"}}}
    m = compute_metrics(read_recording(write_synthetic(tmp_path / "c.mcap", scenario=scen, cones=2)))
    assert m["cones_hit"] == 2


def test_beta_ignored_at_standstill_and_path_end(tmp_path):
    rec = read_recording(write_synthetic(tmp_path / "b.mcap"))
    rec.truth["vx_m_s"][:10] = 0.5
    rec.truth["beta_rad"][5] = 1.0                 # launch: atan2 of nothing
    m = compute_metrics(rec)
    assert m["max_abs_beta_deg"] == pytest.approx(math.degrees(0.06)) and m["completed"]
    assert m["path_end_reached"] is True
    rec.truth["path_end_reached"][:] = 0
    m = compute_metrics(rec)
    assert m["path_end_reached"] is False and m["completed"]     # completed follows done/duration
    assert not check_pass(m, {"path_end_reached": True})[0]


def test_completed_logic(tmp_path):
    # 3 m off the path: not completed
    p = write_synthetic(tmp_path / "off.mcap", lat_dev_peak=3.0)
    m = compute_metrics(read_recording(p))
    assert m["completed"] is False and "off the path" in m["completed_reason"]
    # beta above 10 degrees: not completed
    rec = read_recording(write_synthetic(tmp_path / "ok.mcap"))
    rec.truth["beta_rad"][150] = math.radians(10.5)
    m = compute_metrics(rec)
    assert m["completed"] is False and "beta" in m["completed_reason"]
    # no done flag, the truth stops before the scenario's duration: not reached
    rec = read_recording(write_synthetic(tmp_path / "short.mcap"))
    rec.truth["done"][:] = False
    scen = {**SCENARIO_PATH, "duration_s": 12.0}
    m = compute_metrics(rec, scen)
    assert m["completed"] is False and "not reached" in m["completed_reason"]
    # ... but reaching duration_s counts as the end (the window is then the whole run)
    rec.truth["beta_rad"][450] = 0.01
    rec.truth["lateral_deviation_m"][450] = 0.2
    m = compute_metrics(rec, {**SCENARIO_PATH, "duration_s": 5.0})
    assert m["completed"] is True


def test_task_stats_event(tmp_path):
    ev = {"t_s": 4.9, "kind": "task_stats", "node": "VCU",
          "tasks": {"control_10ms": {"p50_s": 0.0004, "p99_s": 0.0021, "max_s": 0.004},
                    "status_20ms": {"p99_s": 0.0003}}}
    p = write_synthetic(tmp_path / "t.mcap", events=[ev])
    assert compute_metrics(read_recording(p))["vcu_step_p99_ms"] == pytest.approx(2.1)


def test_check_pass():
    metrics = {"max_abs_beta_deg": 3.0, "yaw_rate_mse": 0.002, "completed": True,
               "completed_reason": "ok", "final_speed_kph": 40.0, "cones_hit": None,
               "max_slip_front": 0.5}
    ok, rows = check_pass(metrics, {"max_abs_beta_deg": 5.0, "max_yaw_rate_mse": 0.01,
                                    "completed": True, "min_final_speed_kph": 30.0,
                                    "max_slip_front": 0.6})
    assert ok and all(r["ok"] for r in rows)
    assert [r["op"] for r in rows] == ["<=", "<=", "==", ">=", "<="]
    ok, rows = check_pass(metrics, {"max_abs_beta_deg": 2.5})
    assert not ok and "3 > 2.5" in rows[0]["reason"]
    ok, rows = check_pass(metrics, {"cones_hit": 0})
    assert not ok and "does not apply" in rows[0]["reason"]
    ok, rows = check_pass(metrics, {"max_nonsense": 1.0})
    assert not ok and "unknown metric" in rows[0]["reason"]
    ok, rows = check_pass({**metrics, "completed": False, "completed_reason": "beta 12 deg"},
                          {"completed": True})
    assert not ok and "beta 12 deg" in rows[0]["reason"]
    assert check_pass(metrics, {}) == (True, [])


def test_check_pass_takes_parsed_criteria():
    crit = (scenario.Criterion("max_abs_beta_deg", "max_abs_beta_deg", "<=", 5.0),
            scenario.Criterion("completed", "completed", "==", True),
            scenario.Criterion("min_final_speed_kph", "final_speed_kph", ">=", 50.0))
    metrics = {"max_abs_beta_deg": 3.0, "completed": True, "final_speed_kph": 40.0}
    ok, rows = check_pass(metrics, crit)
    assert not ok and [r["ok"] for r in rows] == [True, True, False]
    # the same criteria as /bench/meta stores them (dataclass dicts)
    as_dicts = [{"key": c.key, "metric": c.metric, "op": c.op, "value": c.value} for c in crit]
    assert check_pass(metrics, as_dicts)[1] == rows


def test_metrics_from_scenario_object(tmp_path):
    from hil_sim.scenario import Scenario
    from plant.setup import DriverSetup, LateralSetup, LongitudinalSetup

    sc = Scenario(
        name="obj", duration_s=5.0,
        driver=DriverSetup(longitudinal=LongitudinalSetup(mode="speed", speed_kph=72.0),
                           lateral=LateralSetup(mode="path", path="dlc-120")),
        pass_table={"max_abs_beta_deg": 5.0})
    rec = read_recording(write_synthetic(tmp_path / "o.mcap", scenario=None))
    m = compute_metrics(rec, sc)
    assert m["mean_traction_force_n"] is None                 # speed mode: not a pedal run
    assert m["max_abs_lateral_deviation_m"] == pytest.approx(1.0)
    assert check_pass(m, sc.pass_criteria)[0]
    assert rec.sim_time_s == pytest.approx(5.0) and m["sim_time_s"] == pytest.approx(5.0)


def test_settled_mask_counts_a_target_only_after_it_was_held_for_a_second():
    t = np.round(np.arange(0.0, 6.0, 0.02), 10)
    target = np.where(t < 1.0, 0.0, np.where(t < 3.0, 1000.0, 500.0))
    target = target + np.where((t > 4.5) & (t < 4.6), 15.0, 0.0)       # inside the 20 N band
    settled = settled_mask(t, target)
    expected = ((t >= 2.02) & (t < 3.0)) | (t >= 4.02)
    np.testing.assert_array_equal(settled, expected)
    assert not settled_mask(t, np.full_like(t, 50.0)).any()              # below 100 N: no target
