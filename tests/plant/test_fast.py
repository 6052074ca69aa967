"""The inlined hot-path derivative equals the readable composed model on random states."""
import random

from plant.model.fast import make_derivative
from plant.model.vehicle import derivative


def test_fast_derivative_equals_reference(params):
    fast = make_derivative(params)
    rng = random.Random(7)
    scales = [100, 10, 3, 40, 3, 1, 8, 8] + [1000, 100, 0.05, 0.05, 100, 100, 250, 20] * 2 + [0.5] * 4 + [0.3] * 4
    worst = 0.0
    for _ in range(300):
        s = [rng.uniform(-1, 1) * v for v in scales]
        if rng.random() < 0.2:
            s[3] = rng.uniform(-0.5, 0.5)          # around standstill (floor speed branch)
        u = ((rng.uniform(-0.3, 0.3),)
             + tuple(rng.uniform(-300, 300) if i % 2 == 0 else rng.uniform(-25, 25) for i in range(4))
             + tuple(rng.uniform(0.05, 1.5) for _ in range(4)))
        a = derivative(s, u, params)
        b = fast(s, u)
        worst = max(worst, max(abs(x - y) / (1 + abs(x)) for x, y in zip(a, b)))
    assert worst < 1e-12


def test_compiled_stepper_equals_python_and_reference(params):
    """The numba-compiled loop (the plant's fast path in both bench modes) against the Python
    loop (the same operations: identical) and the readable model through plant/integrator.py
    (within 1e-9 relative), over 2 s of a torque-driven launch with steering."""
    import math

    from plant.integrator import step as reference_step
    from plant.model.fast import make_stepper
    from plant.model.vehicle import initial_state

    compiled = make_stepper(params, compiled=True)
    python = make_stepper(params, compiled=False)
    s_c = s_p = s_r = initial_state(params, 1.0)
    worst = 0.0
    for k in range(2000):
        trac = 120.0 + 80.0 * math.sin(k / 150.0)
        u = (0.03 * math.sin(k / 400.0), trac, 6.0 * math.sin(k / 40.0), trac, -4.0, 0.9, 0.9, 0.6, 0.6)
        s_c = compiled(s_c, u, 1)
        s_p = python(s_p, u, 1)
        s_r = reference_step(s_r, u, params)
        assert s_c == s_p, f"step {k}: compiled and Python paths differ"
        worst = max(worst, max(abs(a - b) / (1.0 + abs(b)) for a, b in zip(s_c, s_r)))
    assert worst < 1e-9
    assert s_c[3] > 1.5                      # it did accelerate: the comparison is not trivial


def test_plant_array_state_equals_list_state():
    """PlantSim keeps the compiled integrator's state as an array between steps; a run through
    the list entry (`advance` on lists, what the Python path does) gives the same states and
    truth records bit for bit, on a zoned road (mu read from the state each step) with steering
    and inverter commands."""
    from hil_sim.scenario import load_scenario
    from plant.sim import PlantSim

    runs = []
    for arrays in (True, False):
        sim = PlantSim(load_scenario("split-mu-ice-left"))
        assert sim._on_arrays is not None              # the compiled stepper (the bench default)
        if not arrays:
            sim._on_arrays = None
        records = []
        for k in range(1500):
            if k % 5 == 0:
                for axle in "FR":
                    sim.inverters[axle].receive(sim.t_s, 150.0 + 0.05 * k, 8.0 - 0.01 * k, 1, True)
            sim.step(1)
            if k % 10 == 0:
                records.append(sim.truth())
        runs.append((sim.state, records))
    assert runs[0] == runs[1]
    assert runs[0][0][3] > 1.0                         # it moved: the comparison is not trivial
    assert len({r["mu_fl"] for r in runs[0][1]} | {r["mu_fr"] for r in runs[0][1]}) > 1   # two mu zones met


def test_plant_rows_equal_one_call_a_step():
    """On a uniform road the plant computes the inputs up to the next driver update first and
    integrates them in one compiled call (`on_rows`); a run that calls the compiled step once a
    step (`on_rows` off) gives the same states, inputs and truth records bit for bit, with
    stretches that start and end off the 10 ms grid, a steering path driver and inverter commands
    that change between them."""
    from hil_sim.scenario import load_scenario
    from plant.sim import PlantSim

    runs = []
    for rows in (True, False):
        sim = PlantSim(load_scenario("dlc-high-mu"))
        assert not sim.road.zones
        assert sim._on_rows is not None                # the compiled stepper's rows entry
        if not rows:
            sim._on_rows = None
        records = []
        for k in range(400):
            for axle in "FR":
                sim.inverters[axle].receive(sim.t_s, 150.0 + 0.5 * k, 8.0 - 0.1 * k, 1, True)
            sim.step((3, 7, 10, 1, 12, 2)[k % 6])
            records.append((sim.t_s, sim.u, sim.truth()))
        runs.append((sim.state, records))
    assert runs[0] == runs[1]
    assert runs[0][0][3] > 30.0                        # it moved
    assert len({r[2]["steering_wheel_deg"] for r in runs[0][1]}) > 10   # and steered


def test_compiled_rows_equal_compiled_steps(params):
    """`advance.on_rows(x, us)` (one outer step per row) equals `on_arrays` once a row, bit for bit."""
    import math

    import numpy as np

    from plant.model.fast import make_stepper
    from plant.model.vehicle import initial_state

    adv = make_stepper(params, compiled=True)
    x = np.array(initial_state(params, 5.0))
    us = np.array([(0.02 * math.sin(j / 3.0), 100.0 + j, 3.0 - j, 90.0, -2.0, 0.9, 0.9, 0.8, 0.8)
                   for j in range(10)])
    one = x
    for j in range(10):
        one = adv.on_arrays(one, us[j].copy(), 1)
    for m in (1, 4, 10):
        step = x
        for j in range(m):
            step = adv.on_arrays(step, us[j].copy(), 1)
        assert adv.on_rows(x, us[:m]).tolist() == step.tolist()
    assert adv.on_rows(x, us).tolist() == one.tolist() != x.tolist()
