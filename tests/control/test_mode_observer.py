"""The shaft-mode observer's innovation y - C z on Python floats gives numpy's bits
(ecu/control/motor_common.py `ModeObserver.correct`; the bench's traces depend on it).

It holds because the mode's C picks two states (`ModeModel.matrices`, entries 0 and 1
only): each innovation is then one exact subtraction, whatever the order of the sum.
"""
import math
import random

import numpy as np
import pytest

from ecu.control.axle_model import traction_mode, tv_mode
from ecu.control.calibration import load_calibration
from ecu.control.motor_trac import TractionMotorController
from ecu.control.motor_tv import TvMotorController


def _bits(z) -> list:
    return [(float(v), math.copysign(1.0, float(v))) for v in z]


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


def test_the_modes_c_picks_two_states(cal):
    for mode in (traction_mode(cal), tv_mode(cal)):
        C = mode.matrices()[2]
        assert C.shape == (2, 4) and set(C.ravel().tolist()) <= {0.0, 1.0}
        assert C.sum(axis=1).tolist() == [1.0, 1.0]       # one state per measurement


@pytest.mark.parametrize("fresh", [(True, True), (True, False), (False, True)])
def test_correct_gives_numpys_bits(cal, fresh):
    rng = random.Random(7)
    for ctrl in (TractionMotorController(cal), TvMotorController(cal, "F")):
        obs = ctrl.observer
        for _ in range(200):
            z0 = np.array([rng.choice((-1.0, 1.0)) * rng.uniform(0.5, 2.0) * 10.0 ** rng.uniform(-6, 4)
                           for _ in range(4)])
            y = np.array([rng.uniform(-900.0, 900.0), rng.uniform(-200.0, 200.0)])
            obs.z, obs._initialised = z0.copy(), True
            got = obs.correct(float(y[0]), float(y[1]), *fresh)
            innovation = y - obs.C @ z0                                   # numpy's y - C z
            if fresh == (True, True):
                want = z0 + obs.L_both @ innovation
            elif fresh[0]:
                want = z0 + obs.L_motor * innovation[0]
            else:
                want = z0 + obs.L_wheel * innovation[1]
            assert _bits(got) == _bits(want)
