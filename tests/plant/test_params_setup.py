"""Plant parameters and plant setup on the typed-config layer: every bad value is refused with
one line naming the file and the key path; the setup file the bench writes round-trips."""
import json

import pytest

from plant.params import DATA_FILE, ParamsError, load_params, params_from_dict
from plant.setup import SetupError, load_setup, write_setup


def _params_text(tmp_path, old, new):
    base = DATA_FILE.read_text()
    assert old in base
    p = tmp_path / "vehicle.toml"
    p.write_text(base.replace(old, new, 1))
    return p


@pytest.mark.parametrize("old, new, message", [
    ("[body]\n", "[body]\nmass_lb = 3000.0\n", "body.mass_lb: expected one of the keys mass_kg"),     # unknown
    ("tv_ratio = 60.0", 'tv_ratio = "sixty"', 'eawd.tv_ratio: expected a number > 0, got "sixty"'),  # type
    ("cmd_timeout_cycles = 3", "cmd_timeout_cycles = 3.5",
     "inverter.cmd_timeout_cycles: expected an integer >= 1, got 3.5"),                              # type
    ("rho = 0.142857142857", "rho = nan", "eawd.rho: expected a number > 0, got nan"),                # NaN
    ("radius_m = 0.33", "radius_m = -0.33", "tyre.radius_m: expected a number > 0, got -0.33"),      # range
    ('method = "rk2"', 'method = "euler"', 'integrator.method: expected "rk2" | "rk4", got "euler"'),
])
def test_vehicle_params_errors_name_the_key_path(tmp_path, old, new, message):
    from plant.params import load_raw

    p = _params_text(tmp_path, old, new)
    with pytest.raises(ParamsError) as exc:
        params_from_dict(load_raw(p), source=str(p))
    text = str(exc.value)
    assert text.startswith(f"{p}: ") and message in text and "\n" not in text


def test_vehicle_params_load_with_derived_constants():
    p = load_params()
    assert p.traction_motor.max_torque_nm == 250.0 and p.tv_motor.max_torque_nm == 20.0
    assert p.tyre.c_ky_front_n_rad > 0 and p.tyre.long_peak_x > 0
    assert p.integrator.method == "rk2" and p.integrator.substeps == 1


def test_setup_json_round_trip_is_exact(tmp_path):
    from hil_sim.scenario import load_scenario

    for name in ("split-mu-launch", "dlc-low-mu", "launch-low-mu"):
        sc = load_scenario(name)
        f = write_setup(sc.plant_setup(), tmp_path / f"{name}.json")
        back = load_setup(f)
        assert back == sc.plant_setup()
        assert back.road.road() == sc.road.road()              # the plant's Road model, zones included
        # a scenario TOML gives the same setup (its plant tables)
        assert load_setup(sc.source) == back


@pytest.mark.parametrize("data, message", [
    ({"duration_s": 5.0, "road": {"mu": float("nan")}}, "road.mu: expected a friction coefficient in (0, 1.5], got nan"),
    ({"duration_s": 5.0, "road": {"zone": [{"x_min": 5.0, "x_max": 1.0, "mu": 0.3}]}},
     "road.zone[0].x_max: expected a number > x_min = 5"),
    ({"duration_s": 5.0, "initial": {"speed_kph": 300.0}}, "initial.speed_kph: expected a number in [0, 250], got 300.0"),
    ({"duration_s": 5.0, "sensors": {"noise": "yes"}}, 'sensors.noise: expected true or false, got "yes"'),
    ({"duration_s": 5.0, "driver": {"lateral": {"mode": "path"}}}, "driver.lateral.path: expected exactly one of"),
    ({"duration_s": 0.0}, "duration_s: expected a duration > 0 s, got 0.0"),
    ({"duration_s": 5.0, "wind": 3}, "wind: expected one of the keys"),
])
def test_setup_errors(tmp_path, data, message):
    f = tmp_path / "setup.json"
    f.write_text(json.dumps(data))          # NaN as JSON's NaN literal
    with pytest.raises(SetupError) as exc:
        load_setup(f)
    assert str(exc.value).startswith(f"{f}: ") and message in str(exc.value)


def test_plant_process_refuses_a_bad_setup_with_one_line(tmp_path):
    import subprocess
    import sys

    f = tmp_path / "setup.json"
    f.write_text('{"duration_s": 5.0, "road": {"mu": 7}}')
    proc = subprocess.run([sys.executable, "-m", "plant", "--setup", str(f)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "road.mu: expected a friction coefficient" in proc.stderr

