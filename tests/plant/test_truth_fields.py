"""The plant's own truth fields (plant/sim.py `_TRUTH_OWN`) are matched to their values by name:
a reordered `_TRUTH_OWN` gives the same truth records, field for field, and a name that is not a
truth field (or a repeated one) is refused when the module loads."""
import types
from pathlib import Path

import pytest

import plant.sim
from hil_sim.scenario import load_scenario
from plant.truth import TRUTH_FIELDS

SWAPS = (("x_m", "y_m"), ("trac_torque_cmd_f_nm", "tv_torque_cmd_r_nm"), ("t_s", "path_s_m"))


def _sim_module(swaps=()) -> types.ModuleType:
    """plant/sim.py loaded anew with the named entries of its `_TRUTH_OWN` tuple swapped."""
    path = Path(plant.sim.__file__)
    src = path.read_text()
    start = src.index("_TRUTH_OWN = (")
    end = src.index(")", start)
    block = src[start:end]
    for a, b in swaps:
        assert f'"{a}"' in block and f'"{b}"' in block
        block = block.replace(f'"{a}"', "\0").replace(f'"{b}"', f'"{a}"').replace("\0", f'"{b}"')
    mod = types.ModuleType("plant_sim_swapped")
    mod.__file__ = str(path)
    exec(compile(src[:start] + block + src[end:], str(path), "exec"), mod.__dict__)
    return mod


def _records(mod) -> list[dict]:
    sim = mod.PlantSim(load_scenario("dlc-high-mu"))
    out = []
    for k in range(60):
        for axle in "FR":
            sim.inverters[axle].receive(sim.t_s, 100.0 + k, 5.0 - 0.2 * k, 1, True)
        sim.step(10)
        out.append(sim.truth(done=k == 59))
    return out


def test_a_reordered_own_tuple_gives_the_same_truth_records():
    swapped = _sim_module(SWAPS)
    assert swapped._TRUTH_OWN != plant.sim._TRUTH_OWN
    want, got = _records(plant.sim), _records(swapped)
    assert got == want
    assert [list(r) for r in got] == [list(TRUTH_FIELDS)] * len(got)    # the fields' order too
    last = want[-1]
    for a, b in SWAPS:                                  # the swapped fields' values do differ
        assert last[a] != last[b], (a, b)


@pytest.mark.parametrize("own", [("t_s", "x_position"), ("t_s", "x_m", "t_s")])
def test_unknown_or_repeated_own_fields_are_refused(own):
    with pytest.raises(ValueError, match="distinct TRUTH_FIELDS"):
        plant.sim._truth_pickers(own)


def test_truth_names_exactly_the_own_fields():
    """`PlantSim.truth`'s ``own`` dict names each of `_TRUTH_OWN` once and nothing else (a value
    named there but missing from the tuple would be dropped without a word)."""
    import ast
    import inspect
    import textwrap

    tree = ast.parse(textwrap.dedent(inspect.getsource(plant.sim.PlantSim.truth)))
    dicts = [n.value for n in ast.walk(tree) if isinstance(n, ast.Assign)
             and [t.id for t in n.targets if isinstance(t, ast.Name)] == ["own"]]
    assert len(dicts) == 1 and isinstance(dicts[0], ast.Dict)
    keys = [k.value for k in dicts[0].keys]
    assert sorted(keys) == sorted(plant.sim._TRUTH_OWN) and len(set(keys)) == len(keys)
