"""ecu.control.calibration: the shipped file loads; schema violations are one-line errors
naming the file and the key path (typed-config layer)."""
import pytest

from ecu.control.calibration import DEFAULT_PATH, Calibration, CalibrationError, load_calibration


def test_shipped_calibration_loads_with_vehicle_values():
    cal = load_calibration()
    assert isinstance(cal, Calibration)
    v, d = cal.vehicle, cal.drivetrain
    assert v.mass_kg == 1371.0 and v.wheelbase_m == pytest.approx(2.776)
    assert d.sun_to_carrier == pytest.approx(1 / 8)
    # 250 N m through 1/8 -> 2000 N m per axle; pedal F_max = 2 axles * 2000 / 0.33
    assert cal.pedal.max_force_n == pytest.approx(2 * 250 / d.sun_to_carrier / v.wheel_radius_m, rel=1e-3)
    assert (cal.fx_adjust.factor_min, cal.fx_adjust.factor_max) == (0.7, 1.5)
    assert 0.0 < cal.slip.target <= 0.2      # diss. 4.8.2: 0.2; ours 0.1 (calibration.toml [slip])
    assert v.steering_ratio == 16.0 and v.tv_force_max_n == pytest.approx(2 * 600 / 0.33)
    with pytest.raises(AttributeError):
        cal.vehicle.mass_kg = 1.0


def _write(tmp_path, text):
    p = tmp_path / "cal.toml"
    p.write_text(text)
    return p


def test_unknown_section_is_rejected(tmp_path):
    p = _write(tmp_path, DEFAULT_PATH.read_text() + "\n[bogus]\nx = 1\n")
    with pytest.raises(CalibrationError, match=r"cal\.toml: bogus: expected one of the keys vehicle, "
                                               r"drivetrain.*got an unknown key"):
        load_calibration(p)


def test_unknown_key_missing_key_and_type(tmp_path):
    base = DEFAULT_PATH.read_text()
    with pytest.raises(CalibrationError, match=r"vehicle\.mass_lb: expected one of the keys .* unknown key"):
        load_calibration(_write(tmp_path, base.replace("[vehicle]\n", "[vehicle]\nmass_lb = 3000\n")))
    with pytest.raises(CalibrationError, match=r"vehicle\.mass_kg: expected a number > 0 \(required key\)"):
        load_calibration(_write(tmp_path, base.replace("mass_kg = 1371.0", "")))
    with pytest.raises(CalibrationError, match=r"vehicle\.mass_kg: expected a number > 0, got \"heavy\""):
        load_calibration(_write(tmp_path, base.replace("mass_kg = 1371.0", 'mass_kg = "heavy"')))
    with pytest.raises(CalibrationError, match="expected an existing calibration file"):
        load_calibration(tmp_path / "nope.toml")


@pytest.mark.parametrize("old, new, message", [
    ("mass_kg = 1371.0", "mass_kg = nan", "vehicle.mass_kg: expected a number > 0, got nan"),      # NaN
    ("mass_kg = 1371.0", "mass_kg = inf", "vehicle.mass_kg: expected a number > 0, got inf"),      # inf
    ("mass_kg = 1371.0", "mass_kg = -5.0", "vehicle.mass_kg: expected a number > 0, got -5.0"),    # range
    ("target = 0.05", "target = 1.5", "slip.target: expected a number in [0, 1], got 1.5"),          # range
    ("substeps = 4", "substeps = 0", "coo_fx.substeps: expected an integer >= 1, got 0"),          # range
    ("substeps = 4", "substeps = 4.0", "coo_fx.substeps: expected an integer >= 1, got 4.0"),      # type
    ("freeze_when_slip_limited = true", "freeze_when_slip_limited = 1",
     "fx_adjust.freeze_when_slip_limited: expected true or false, got 1"),                         # type
    ("factor_max = 1.5", "factor_max = 0.5", "fx_adjust.factor_max: expected a number >= factor_min"),
    ("[slip]\n", "[slip]\nlaunch_regulation_alike_width = -0.005\n",                               # range
     "slip.launch_regulation_alike_width: expected a number >= 0, got -0.005"),
])
def test_bad_values_name_the_key_path(tmp_path, old, new, message):
    base = DEFAULT_PATH.read_text()
    assert old in base
    with pytest.raises(CalibrationError) as exc:
        load_calibration(_write(tmp_path, base.replace(old, new, 1)))
    text = str(exc.value)
    assert "\n" not in text and text.startswith(f"{tmp_path / 'cal.toml'}: ")
    assert message in text
