"""The compiled CooFx step (ecu/control/coo_fx_compiled.py) gives the numpy form's bits.

The VCU's tyre-force observer runs compiled by default; the bench's traces are those of the numpy
form, so the compiled step must give its bits: each state and force, signed zeros included, over
inputs spanning many magnitudes, a closed loop (its own states fed back, as in the VCU) and a
recorded-like drive, and ``HILSIM_VCU_COMPILED=0`` / ``compiled=False`` keep the numpy form.
By default it is compiled where the host declared that numba runs in the process anyway
(`hil_sim.core.numba_jit.set_numba_host`: the in-process bench), whichever module imported numba first.
"""
import math
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ecu.control import coo_fx_compiled
from ecu.control.calibration import load_calibration
from ecu.control.longitudinal import CooFx
from hil_sim.core.childenv import child_env
from hil_sim.core.numba_jit import set_numba_host

pytest.importorskip("numba")


sys.path.insert(0, str(Path(__file__).parent))
from float_cases import bits as _bits, random_value as _value  # noqa: E402


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


@pytest.fixture
def numba_host():
    """This process declared a numba host (as the in-process bench does), withdrawn after."""
    old = set_numba_host(True)
    yield
    set_numba_host(old)


def test_compiled_by_default_on_a_numba_host_and_switch_off(cal, monkeypatch, numba_host):
    monkeypatch.delenv("HILSIM_VCU_COMPILED", raising=False)
    assert CooFx(cal).compiled
    assert not CooFx(cal, compiled=False).compiled
    monkeypatch.setenv("HILSIM_VCU_COMPILED", "0")
    assert not CooFx(cal).compiled
    assert CooFx(cal, compiled=True).compiled


def test_numpy_form_by_default_without_a_host_even_with_numba_loaded(cal, monkeypatch):
    """numba is loaded in this process (importorskip), but no host declared it: the numpy form."""
    monkeypatch.delenv("HILSIM_VCU_COMPILED", raising=False)
    assert "numba" in sys.modules
    assert not CooFx(cal).compiled
    monkeypatch.setenv("HILSIM_VCU_COMPILED", "1")
    assert CooFx(cal).compiled


def _fresh(env: dict, numba_first: bool = False, host: bool = False) -> list[str]:
    code = ("import sys; " + ("import numba; " if numba_first else "")
            + ("from hil_sim.core.numba_jit import set_numba_host; set_numba_host(True); " if host else "")
            + "from ecu.control.calibration import load_calibration; "
            "from ecu.control.longitudinal import CooFx; c = CooFx(load_calibration()); "
            "print(c.compiled, 'numba' in sys.modules)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**child_env(), **env})
    return run.stdout.split()


def test_a_process_without_numba_keeps_the_numpy_form(monkeypatch):
    """By default a process of its own (the 5-process bench's VCU) does not load numba for the
    observer; HILSIM_VCU_COMPILED=1 does."""
    monkeypatch.delenv("HILSIM_VCU_COMPILED", raising=False)
    assert _fresh({}) == ["False", "False"]
    assert _fresh({"HILSIM_VCU_COMPILED": "1"}) == ["True", "True"]


def test_the_default_does_not_depend_on_who_imported_numba_first(monkeypatch):
    """The same decision whether numba was imported before CooFx is built or not: numpy without a
    host declaration, compiled with one."""
    monkeypatch.delenv("HILSIM_VCU_COMPILED", raising=False)
    assert _fresh({}, numba_first=True) == ["False", "True"]
    assert _fresh({}, numba_first=False, host=True) == ["True", "True"]
    assert _fresh({}, numba_first=True, host=True) == ["True", "True"]


def test_kernel_is_the_numpy_form_bit_for_bit(cal, numba_host):
    """One step from random states and inputs (every magnitude, signed zeros): next state and
    forces as numpy gives them."""
    wosa = CooFx(cal).wosa
    kernel, p = coo_fx_compiled.compiled_coo_fx(wosa)
    rng = random.Random(21)
    out = np.empty(6)
    for _ in range(5000):
        x = np.array([_value(rng) for _ in range(6)])
        wl, wr, tq = _value(rng), _value(rng), _value(rng)
        ref_x, ref_u = coo_fx_compiled.numpy_step(wosa, x, wl, wr, tq)
        u = kernel(p, x, out, wl, wr, tq)
        assert [_bits(v) for v in u] == [_bits(v) for v in ref_u.tolist()], (x.tolist(), wl, wr, tq)
        assert [_bits(v) for v in out.tolist()] == [_bits(v) for v in ref_x.tolist()], (x.tolist(), wl, wr, tq)


def test_closed_loop_steps_are_the_numpy_form(cal, numba_host):
    """CooFx fed with a launch-like drive (torque ramp, wheels spinning up, noise): every force
    and state of the compiled observer equals the numpy one, over its own fed-back states."""
    fast, ref = CooFx(cal), CooFx(cal, compiled=False)
    assert fast.compiled and not ref.compiled
    rng = random.Random(22)
    vx = 0.0
    for k in range(3000):
        if k == 1500:                       # an ESC loss and back: the observer starts again
            fast.reset()
            ref.reset()
        tq = min(250.0, 0.5 * k) + rng.gauss(0.0, 2.0)
        vx += 0.01 * 2.0
        wl = vx / cal.vehicle.wheel_radius_m * (1.0 + 0.05 * math.sin(0.01 * k)) + rng.gauss(0.0, 0.05)
        wr = vx / cal.vehicle.wheel_radius_m * (1.0 + 0.02 * math.cos(0.013 * k)) + rng.gauss(0.0, 0.05)
        a, b = fast.step(tq, wl, wr, vx), ref.step(tq, wl, wr, vx)
        assert [_bits(v) for v in a] == [_bits(v) for v in b], k
        assert _bits(fast.axle_force_n) == _bits(ref.axle_force_n)
        assert fast.x.tolist() == ref.x.tolist(), k
    assert fast.force_n.tolist() == ref.force_n.tolist()


def test_other_shapes_get_no_kernel(cal):
    from ecu.control.wosa import LinearWosa

    assert coo_fx_compiled.compiled_coo_fx(LinearWosa([[0.0]], [[1.0]], [[1.0]], 0.01, 1.0, 0.0), True) is None


def test_a_kernel_that_differs_is_refused(cal, numba_host):
    """The start-up check refuses a kernel that is not the numpy form (as another CPU's BLAS
    kernel would make it): CooFx then keeps the numpy form."""
    wosa = CooFx(cal).wosa
    kernel, p = coo_fx_compiled.compiled_coo_fx(wosa)
    assert coo_fx_compiled.self_check(kernel, p, wosa)
    p_off = p.copy()
    p_off[25] = np.nextafter(p_off[25], np.inf)          # one bit off in A_bar[1, 1]
    assert not coo_fx_compiled.self_check(kernel, p_off, wosa)


def test_a_kernel_that_differs_in_a_zeros_sign_only_is_refused(cal, monkeypatch):
    """Bit for bit means the bytes: -0.0 where the numpy form gives 0.0 is a difference (the two
    compare equal as floats)."""
    wosa = CooFx(cal).wosa
    monkeypatch.setattr(coo_fx_compiled, "numpy_step", lambda w, x, wl, wr, tq: (np.zeros(6), np.zeros(2)))

    def signed_zeros(p, x, out, wl, wr, tq):
        out[:] = -0.0
        return (-0.0, -0.0)

    def zeros(p, x, out, wl, wr, tq):
        out[:] = 0.0
        return (0.0, 0.0)

    assert coo_fx_compiled.self_check(zeros, None, wosa, n=3)
    assert not coo_fx_compiled.self_check(signed_zeros, None, wosa, n=3)


def test_a_compiled_path_that_fails_to_build_falls_back_to_numpy(cal, monkeypatch, numba_host):
    """numba compiles at the kernel's first call, inside the start-up check: a typing, lowering
    or cache error there gives the numpy form (with a warning), not a VCU that cannot start."""
    def broken():
        raise RuntimeError("numba lowering error (simulated)")

    monkeypatch.setattr(coo_fx_compiled, "_build_kernel", broken)
    monkeypatch.setattr(coo_fx_compiled, "_KERNEL", [])
    monkeypatch.setattr(coo_fx_compiled, "_CHECKED", {})
    monkeypatch.delenv("HILSIM_VCU_COMPILED", raising=False)
    fx = CooFx(cal)
    assert not fx.compiled
    assert fx.step(10.0, 30.0, 30.0, 9.0) == CooFx(cal, compiled=False).step(10.0, 30.0, 30.0, 9.0)
