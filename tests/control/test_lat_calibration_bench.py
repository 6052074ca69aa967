"""Lateral calibration loader and the NLMPC benchmark tool (structure only, no timing limits)."""
import msgspec
import pytest

from ecu.control.lateral.calibration import DEFAULT_PATH, LateralCalibrationError, load_lateral_calibration

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def test_vehicle_is_the_ecu_calibration_vehicle(tmp_path):
    from ecu.control.calibration import load_calibration

    cal = load_lateral_calibration()
    assert cal.vehicle == load_calibration().vehicle             # the ECU's one vehicle copy
    assert cal.vehicle_source.endswith("calibration.toml")
    assert cal.vehicle.tv_force_max_n == pytest.approx(2 * 600 / 0.33)
    assert cal.vehicle.understeer_gradient_rad_s2_m > 0
    heavier = msgspec.structs.replace(cal.vehicle, mass_kg=1500.0)
    assert load_lateral_calibration(vehicle=heavier).vehicle.mass_kg == 1500.0


@pytest.mark.parametrize("old, new, message", [
    ("mz_max_nm = 5636.0", "mz_max_nm = 5636.0\nmz_min_nm = 1.0", "lateral.mz_min_nm: expected one of the keys"),
    ("mz_max_nm = 5636.0", 'mz_max_nm = "big"', 'lateral.mz_max_nm: expected a number > 0, got "big"'),
    ("mz_max_nm = 5636.0", "mz_max_nm = nan", "lateral.mz_max_nm: expected a number > 0, got nan"),
    ("prediction_horizon = 20", "prediction_horizon = 0", "nlmpc.prediction_horizon: expected an integer >= 1"),
    ('limit_mode = "ay"', 'limit_mode = "g"', 'yaw_reference.limit_mode: expected "ay" | "friction", got "g"'),
])
def test_errors_name_file_and_key_path(tmp_path, old, new, message):
    base = DEFAULT_PATH.read_text()
    assert old in base
    bad = tmp_path / "lateral.toml"
    bad.write_text(base.replace(old, new, 1))
    with pytest.raises(LateralCalibrationError) as exc:
        load_lateral_calibration(bad)
    assert str(exc.value).startswith(f"{bad}: ") and message in str(exc.value) and "\n" not in str(exc.value)


def test_missing_section_and_file(tmp_path):
    bad = tmp_path / "lateral.toml"
    bad.write_text("[lateral]\ntask_period_s = 0.01\n")
    with pytest.raises(LateralCalibrationError, match=r"lateral\.min_speed_on_m_s: expected .*required key"):
        load_lateral_calibration(bad)
    with pytest.raises(LateralCalibrationError, match="expected an existing lateral calibration file"):
        load_lateral_calibration(tmp_path / "nope.toml")


def test_bench_tool_runs():
    from tools.bench_nlmpc import run_benchmarks
    res = run_benchmarks(duration_s=1.5, slsqp_every=15)
    assert res["nlmpc"]["prediction_horizon"] == 20
    nl, sl = res["nlmpc"], res["slsqp"]["slsqp_time"]
    assert nl["n"] == 150 and sl["n"] == 10               # every step timed; every 15th re-solved
    assert 0.0 < nl["p50_ms"] <= nl["p99_ms"] <= nl["max_ms"] and 0.0 < sl["p50_ms"] <= sl["max_ms"]
    assert abs(res["slsqp"]["cost_gap_rel_mean"]) < 1e-3        # same problem, same optimum
    assert set(res["chain"]) == {"off", "wosa", "nlmpc", "flc", "smc"}
    assert "r_0_deadbeat_noise_0.0017" in res["wosa_r"]
