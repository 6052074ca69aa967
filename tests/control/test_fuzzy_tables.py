"""ecu.control.fuzzy: compiled tables equal skfuzzy's own inference; schema checks."""
import numpy as np
import pytest

from tools.bench_fuzzy import run_benchmark
from ecu.control.fuzzy import (FUZZY_DIR, FuzzyDefinitionError, load_rule_set, load_table,
                               shipped_rule_sets)

OWN_TABLES = ["split_ax", "fx_adjust", "slip_limit"]


@pytest.mark.parametrize("name", shipped_rule_sets())
def test_table_matches_skfuzzy_within_half_percent(name):
    rs = load_rule_set(FUZZY_DIR / f"{name}.toml")
    lut = load_table(name)
    out_range = rs.output.hi - rs.output.lo
    rng = np.random.default_rng(1)
    if len(rs.inputs) == 1:
        # random points fall between the table's nodes, where interpolation errs most
        xs = np.concatenate([[rs.inputs[0].lo, rs.inputs[0].hi], rng.uniform(rs.inputs[0].lo, rs.inputs[0].hi, 400)])
        err = max(abs(lut(float(x)) - rs.infer_skfuzzy(float(x))) for x in xs)
    else:
        g = [rng.uniform(v.lo, v.hi, 20) for v in rs.inputs]
        err = max(abs(lut(float(a), float(b)) - rs.infer_skfuzzy(float(a), float(b))) for a in g[0] for b in g[1])
    assert err <= 0.005 * out_range


def test_own_tables_shipped():
    assert set(OWN_TABLES) <= set(shipped_rule_sets())


def test_table_clamps_outside_universe_and_is_cached():
    lut = load_table("split_ax")
    assert load_table("split_ax") is lut
    assert lut(-100.0) == pytest.approx(lut(-8.0))
    assert lut(100.0) == pytest.approx(lut(8.0))
    arr = lut(np.array([-100.0, 0.0, 100.0]))
    assert arr[0] == pytest.approx(lut(-8.0)) and arr[2] == pytest.approx(lut(8.0))


TWO_D = """
name = "two"
lut_points = 21
rules = ["N, N -> LO", "N, P -> MID", "P, N -> MID", "P, P -> HI"]
[[inputs]]
name = "a"
universe = [-1.0, 1.0]
step = 0.01
[inputs.sets]
N = { trapmf = [-1.0, -1.0, -0.5, 0.5] }
P = { trapmf = [-0.5, 0.5, 1.0, 1.0] }
[[inputs]]
name = "b"
universe = [0.0, 2.0]
step = 0.01
[inputs.sets]
N = { trimf = [0.0, 0.0, 2.0] }
P = { trimf = [0.0, 2.0, 2.0] }
[output]
name = "y"
universe = [0.0, 1.0]
step = 0.005
[output.sets]
LO = { trimf = [0.0, 0.1, 0.2] }
MID = { trimf = [0.4, 0.5, 0.6] }
HI = { trimf = [0.8, 0.9, 1.0] }
"""


def test_two_input_rule_set_bilinear(tmp_path):
    p = tmp_path / "two.toml"
    p.write_text(TWO_D)
    rs = load_rule_set(p)
    lut = rs.compile()
    for a, b in [(-1, 0), (1, 2), (0.3, 1.1), (-0.7, 1.7), (5, -3)]:
        assert lut(a, b) == pytest.approx(rs.infer_skfuzzy(a, b), abs=0.01)
    assert lut(-1, 0) < lut(0, 1) < lut(1, 2)


@pytest.mark.parametrize("bad, msg", [
    ('"N, N -> LO"', "names 2 input set"),
    ('"X -> LO"', "has no set 'X'"),
])
def test_bad_rules_are_reported(tmp_path, bad, msg):
    text = TWO_D.replace('rules = ["N, N -> LO", "N, P -> MID", "P, N -> MID", "P, P -> HI"]', f"rules = [{bad}]")
    text = text.split("[[inputs]]", 2)
    text = text[0] + "[[inputs]]" + text[1]                  # keep one input
    text += '[output]\nname = "y"\nuniverse = [0.0, 1.0]\nstep = 0.01\n[output.sets]\nLO = { trimf = [0.0, 0.1, 0.2] }\n'
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(FuzzyDefinitionError, match=msg):
        load_rule_set(p)


def test_uncovered_universe_is_rejected(tmp_path):
    p = tmp_path / "gap.toml"
    p.write_text(TWO_D.replace("P = { trapmf = [-0.5, 0.5, 1.0, 1.0] }", "P = { trapmf = [0.6, 0.8, 1.0, 1.0] }"))
    with pytest.raises(FuzzyDefinitionError, match="no set covers a"):
        load_rule_set(p)


def test_benchmark_reports_speedup():
    """Reports the numbers; no pass/fail on wall-clock speed (shared CPUs)."""
    res = run_benchmark(n_skfuzzy=3, n_lut=50, names=["split_ax"], verbose=False)
    r = res["split_ax"]
    assert set(r) == {"skfuzzy_s", "lut_s", "speedup"}
    assert r["skfuzzy_s"] > 0.0 and r["lut_s"] > 0.0 and r["speedup"] == pytest.approx(r["skfuzzy_s"] / r["lut_s"])
