"""Scenario loader (hil_sim/scenario.py): every shipped file loads; each error case raises
ScenarioError with one line naming the file, the key and the expectation."""
import textwrap

import pytest

from hil_sim.scenario import (ScenarioError, apply_overrides, list_scenarios, load_scenario,
                              scenario_from_dict)

SHIPPED = ["launch-high-mu", "launch-low-mu", "dlc-high-mu", "dlc-low-mu", "iso3888-1",
           "dlc-low-mu-tv-off", "dlc-low-mu-unlimited", "dlc-high-mu-tv-off",
           "launch-low-mu-no-slip-control", "launch-high-mu-no-fx-adjust", "split-mu-launch"]

BASE = textwrap.dedent("""\
    name = "t"
    duration_s = 5.0
    seed = 3
    [initial]
    speed_kph = 50.0
    [road]
    mu = 0.8
    [driver.longitudinal]
    mode = "pedal"
    points = [[0.0, 0.0], [1.0, 30.0]]
    [driver.lateral]
    mode = "path"
    path = "dlc-120"
    [ecu]
    controller = "nlmpc"
    [pass]
    max_abs_beta_deg = 3.0
    """)


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_all_shipped_scenarios_load():
    names = list_scenarios()
    for n in SHIPPED:
        assert n in names
    for n in names:
        sc = load_scenario(n)
        assert sc.name == n and sc.duration_s > 0 and sc.description


def test_base_parses(tmp_path):
    sc = load_scenario(_write(tmp_path, BASE))
    assert sc.seed == 3 and sc.road.mu == 0.8 and sc.ecu.controller == "nlmpc"
    assert sc.driver.longitudinal.points == ((0.0, 0.0), (1.0, 30.0))
    assert sc.driver.lateral.path == "dlc-120"
    (c,) = sc.pass_criteria
    assert (c.metric, c.op, c.value) == ("max_abs_beta_deg", "<=", 3.0)
    assert c.check({"max_abs_beta_deg": 2.0}) is True and c.check({"max_abs_beta_deg": 4.0}) is False


def test_criteria_prefixes():
    sc = scenario_from_dict({"name": "x", "duration_s": 1.0,
                             "pass": {"max_cones_hit": 0, "min_mean_traction_force_n": 3430.0,
                                      "max_slip_front": 0.3, "completed": True}})
    got = {(c.metric, c.op) for c in sc.pass_criteria}
    assert got == {("cones_hit", "<="), ("mean_traction_force_n", ">="), ("max_slip_front", "<="),
                   ("completed", "==")}


def test_specific_cases():
    sc = load_scenario("launch-low-mu")
    assert sc.road.mu == 0.3 and sc.driver.longitudinal.mode == "pedal"
    assert max(p for _t, p in sc.driver.longitudinal.points) == pytest.approx(66.0)
    sc = load_scenario("split-mu-launch")
    assert sc.road.zones and sc.road.zones[0].mu == 0.3
    assert load_scenario("dlc-low-mu-tv-off").ecu.tv_enable is False
    assert load_scenario("dlc-low-mu-unlimited").ecu.yaw_ref_limit is False
    assert load_scenario("launch-low-mu-no-slip-control").ecu.slip_control is False
    assert load_scenario("launch-high-mu-no-fx-adjust").ecu.fx_adjust is False


@pytest.mark.parametrize("old, new, key", [
    ('seed = 3', 'seed = 3\ncolour = "red"', "colour"),                                     # unknown key
    ('mode = "pedal"', 'mode = "pedal"\nspeed_kpj = 3', "driver.longitudinal.speed_kpj"),   # unknown nested
    ('duration_s = 5.0', 'duration_s = "5"', "duration_s"),                                # wrong type
    ('seed = 3', 'seed = 3.5', "seed"),                                                    # wrong type
    ('controller = "nlmpc"', 'controller = "pid"', "ecu.controller"),                      # bad choice
    ('controller = "nlmpc"', 'controller = "wosa"\ntv_enable = "yes"', "ecu.tv_enable"),   # wrong type
    ('mu = 0.8', 'mu = 0.0', "road.mu"),                                                   # mu range
    ('mu = 0.8', 'mu = 1.6', "road.mu"),
    ('path = "dlc-120"', 'path = "dlc-99"', "driver.lateral.path"),                         # unknown path
    ('mode = "path"\npath = "dlc-120"', 'mode = "path"', "driver.lateral.path"),            # missing path
    ('points = [[0.0, 0.0], [1.0, 30.0]]', 'points = []', "driver.longitudinal.points"),    # empty profile
    ('points = [[0.0, 0.0], [1.0, 30.0]]', 'points = [[1.0, 0.0], [0.5, 30.0]]', "driver.longitudinal.points[1]"),
    ('points = [[0.0, 0.0], [1.0, 30.0]]', 'points = [[0.0, 0.0], [1.0, 130.0]]', "driver.longitudinal.points[1]"),
    ('max_abs_beta_deg = 3.0', 'max_abs_bta_deg = 3.0', "pass.max_abs_bta_deg"),           # unknown metric
    ('name = "t"\n', '', "name"),                                                          # missing name
])
def test_error_cases_are_one_line_naming_file_and_key(tmp_path, old, new, key):
    assert old in BASE
    p = _write(tmp_path, BASE.replace(old, new, 1))
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(str(p) + ": ")
    assert f": {key}: expected " in msg


@pytest.mark.parametrize("old, new, message", [
    ("mu = 0.8", "mu = nan", "road.mu: expected a friction coefficient in (0, 1.5], got nan"),         # NaN
    ("speed_kph = 50.0", "speed_kph = inf", "initial.speed_kph: expected a number in [0, 250], got inf"),
    ("speed_kph = 50.0", "speed_kph = 251.0", "initial.speed_kph: expected a number in [0, 250], got 251.0"),
    ("seed = 3", "seed = -1", "seed: expected an integer >= 0, got -1"),                                 # range
    ("mu = 0.8", 'mu = "ice"', 'road.mu: expected a friction coefficient in (0, 1.5], got "ice"'),       # type
    ("[ecu]\n", "[ecu]\nspeed_hodl = true\n", "ecu.speed_hodl: expected one of the keys controller"),   # unknown
    ('controller = "nlmpc"', 'controller = "nlmpc"\nmz_ftv_surface = "steep"',
     'ecu.mz_ftv_surface: expected "linear" | "deadband" | "nonlinear", got "steep"'),
    ("max_abs_beta_deg = 3.0", "max_abs_beta_deg = nan", "pass.max_abs_beta_deg: expected a number or true or "
                                                         "false, got nan"),
    ("max_abs_beta_deg = 3.0", "completed = 1", "pass.completed: expected true or false, got 1.0"),
])
def test_bad_values_give_the_key_path(tmp_path, old, new, message):
    assert old in BASE
    p = _write(tmp_path, BASE.replace(old, new, 1))
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    text = str(exc.value)
    assert "\n" not in text and text.startswith(f"{p}: ") and message in text


def test_unknown_criterion_lists_the_valid_names(tmp_path):
    from hil_sim.metric_registry import NUMERIC_METRICS

    p = _write(tmp_path, BASE.replace("max_abs_beta_deg = 3.0", "max_abs_bta_deg = 3.0"))
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    text = str(exc.value)
    assert "\n" not in text and "pass.max_abs_bta_deg: expected max_<metric>, min_<metric>" in text
    assert all(name in text for name in NUMERIC_METRICS) and "completed / path_end_reached" in text


def test_bench_refuses_a_bad_scenario_with_exit_2_and_one_line(tmp_path):
    import subprocess
    import sys

    p = _write(tmp_path, BASE.replace("mu = 0.8", "mu = nan"))
    proc = subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--scenario", str(p), "--out",
                           str(tmp_path / "run")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"hil-sim bench: {p}: road.mu: expected a friction coefficient in (0, 1.5], got nan"
    assert not (tmp_path / "run").exists()


def test_ecu_table_is_the_vcu_options():
    from ecu.vcu.options import CONTROLLERS, VcuOptions

    sc = load_scenario("dlc-low-mu-tv-off")
    assert isinstance(sc.ecu, VcuOptions) and sc.ecu.tv_enable is False
    assert CONTROLLERS == ("wosa", "nlmpc", "flc", "smc", "off")
    plant = sc.plant_setup()
    assert (plant.road, plant.driver, plant.seed, plant.duration_s) == (sc.road, sc.driver, sc.seed, sc.duration_s)


def test_zone_errors(tmp_path):
    text = BASE + "\n[[road.zone]]\nx_min = 10.0\nx_max = 5.0\nmu = 0.3\n"
    text = text.replace("[pass]\nmax_abs_beta_deg = 3.0\n", "")
    with pytest.raises(ScenarioError, match=r"road\.zone\[0\]\.x_max: expected"):
        load_scenario(_write(tmp_path, text))
    text2 = text.replace("x_max = 5.0", "x_max = 50.0").replace("mu = 0.3", "mu = 2.0")
    with pytest.raises(ScenarioError, match=r"road\.zone\[0\]\.mu: expected a friction coefficient"):
        load_scenario(_write(tmp_path, text2, "z2.toml"))


def test_steer_profile_and_invalid_toml(tmp_path):
    text = BASE.replace('mode = "path"\npath = "dlc-120"', 'mode = "steer"\npoints = [[0.0, 0.0], [2.0, 45.0]]')
    sc = load_scenario(_write(tmp_path, text))
    assert sc.driver.lateral.points[-1] == (2.0, 45.0)
    with pytest.raises(ScenarioError, match=r"toml: expected valid TOML"):
        load_scenario(_write(tmp_path, "name = \n", "bad.toml"))


def test_unknown_name_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="shipped scenario name"):
        load_scenario("no-such-scenario")
    with pytest.raises(ScenarioError, match="existing scenario file"):
        load_scenario(tmp_path / "nope.toml")


def test_overrides():
    sc = load_scenario("dlc-low-mu")
    o = apply_overrides(sc, controller="smc", seed=9, mu=0.4, tv_enable=False, duration_s=3.0)
    assert (o.ecu.controller, o.seed, o.road.mu, o.ecu.tv_enable, o.duration_s) == ("smc", 9, 0.4, False, 3.0)
    assert sc.ecu.controller == "wosa"                  # original untouched
    with pytest.raises(ScenarioError, match="ecu.controller: expected"):
        apply_overrides(sc, controller="lqr")
    with pytest.raises(ScenarioError, match="road.mu: expected"):
        apply_overrides(sc, mu=3.0)


def test_scenarios_cli(tmp_path, capsys):
    import argparse

    from hil_sim import scenario_cli

    parser = argparse.ArgumentParser()
    scenario_cli.add_arguments(parser)
    assert scenario_cli.run(parser.parse_args([])) == 0
    out = capsys.readouterr().out
    assert "dlc-low-mu " in out and "launch-high-mu " in out
    assert scenario_cli.run(parser.parse_args(["dlc-high-mu"])) == 0
    assert ": ok: dlc-high-mu" in capsys.readouterr().out
    bad = _write(tmp_path, BASE.replace('mu = 0.8', 'mu = 9.0'))
    assert scenario_cli.run(parser.parse_args([str(bad)])) == 2
    err = capsys.readouterr().err.strip()
    assert "road.mu: expected" in err and "\n" not in err
