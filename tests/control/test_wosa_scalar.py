"""The scalar forms of the WOSA solver give the numpy forms' bits (the bench's traces depend on it).

`LinearWosa.control1` / `predict_state1` replace numpy products of one-row matrices by Python
sums (left to right from +0.0); the MCU controllers, the vehicle WOSA and the Vx observer run
on them. Each is checked bit for bit, signed zeros included, against the numpy form on the
shipped calibration's solvers over inputs spanning many magnitudes.
"""
import random
import sys
from pathlib import Path

import numpy as np
import pytest

from ecu.control.calibration import load_calibration
from ecu.control.longitudinal import CooFx, CooVx, VehicleWosa
from ecu.control.motor_trac import TractionMotorController
from ecu.control.motor_tv import TvMotorController
from ecu.control.wosa import LinearWosa


sys.path.insert(0, str(Path(__file__).parent))
from float_cases import bits as _bits, random_value as _value  # noqa: E402


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


def _solvers(cal):
    return {
        "trac": TractionMotorController(cal).wosa,
        "tv_front": TvMotorController(cal, "F").wosa,
        "tv_rear": TvMotorController(cal, "R").wosa,
        "vehicle": VehicleWosa(cal).wosa,
        "coo_vx": CooVx(cal).wosa,
    }


def test_control1_is_control_bit_for_bit(cal):
    rng = random.Random(12)
    for name, w in _solvers(cal).items():
        n = w.A.shape[0]
        q = 0 if w.E is None else w.E.shape[1]
        for _ in range(3000):
            x = tuple(_value(rng) for _ in range(n))
            y_ref = _value(rng)
            ex = tuple(_value(rng) for _ in range(q)) if q else None
            ref = float(w.control(np.array(x), [y_ref], None if ex is None else list(ex))[0])
            assert _bits(w.control1(x, y_ref, ex)) == _bits(ref), (name, x, y_ref, ex)


def test_predict_state1_is_predict_state_bit_for_bit(cal):
    rng = random.Random(13)
    w = CooVx(cal).wosa
    for _ in range(3000):
        x0, u0 = _value(rng), _value(rng)
        ref = float(w.predict_state([x0], [u0])[0])
        assert _bits(w.predict_state1(x0, (u0,))) == _bits(ref)


def test_scalar_forms_refuse_other_shapes(cal):
    coo = CooFx(cal).wosa                     # two outputs, two inputs, six states
    with pytest.raises(ValueError, match="one output"):
        coo.control1((0.0,) * 6, 1.0)
    with pytest.raises(ValueError, match="one state"):
        coo.predict_state1(0.0, (0.0, 0.0))
    mcu = TractionMotorController(cal).wosa   # exogenous input: predict_state1 does not apply
    with pytest.raises(ValueError, match="no exogenous"):
        LinearWosa([[0.0]], [[1.0]], [[1.0]], 0.01, 1.0, 0.0, E=[[1.0]]).predict_state1(0.0, (1.0,))
    assert mcu.control1((0.0,) * 6, 0.0, (0.0, 0.0)) == 0.0


def test_coo_fx_axle_force_is_the_numpy_sum(cal):
    rng = random.Random(14)
    coo = CooFx(cal)
    for _ in range(500):
        coo.step(_value(rng), _value(rng), _value(rng), abs(_value(rng)))
        assert _bits(coo.axle_force_n) == _bits(coo.force_n.sum())


def test_mode_observer_correct_is_the_numpy_form(cal):
    """The shaft-mode observer's innovation y - C z on Python floats (C picks states) gives the
    bits of numpy's product, signed zeros included, for every freshness pattern."""
    rng = random.Random(15)
    for ctl in (TractionMotorController(cal), TvMotorController(cal, "R")):
        obs = ctl.observer
        for _ in range(2000):
            z = np.array([_value(rng) for _ in range(4)])
            w_m, w_w = _value(rng), _value(rng)
            fresh = (rng.random() < 0.5, rng.random() < 0.5)
            innov = np.array([w_m, w_w]) - obs.C @ z
            if fresh[0] and fresh[1]:
                ref = z + obs.L_both @ innov
            elif fresh[0]:
                ref = z + obs.L_motor * innov[0]
            elif fresh[1]:
                ref = z + obs.L_wheel * innov[1]
            else:
                ref = z
            obs.z, obs._initialised = z.copy(), True
            got = obs.correct(w_m, w_w, *fresh)
            assert [_bits(v) for v in got] == [_bits(v) for v in ref]
