"""`CooFx.step` compiled with numba, bit for bit what its numpy form gives on this machine.

`CooFx.step` (ecu/control/longitudinal.py) is nine numpy matrix-vector products on 6-element
states (about 40 us of numpy call overhead per axle and task, the VCU step's largest single
item). numpy hands each ``A @ x`` of float64 arrays to OpenBLAS's ``dgemv`` (transposed: a row
of A is a contiguous column for it), whose Haswell kernel fuses multiply-adds; the products'
bits follow from its order of operations, which `_row` and `_pair` repeat with LLVM's
``llvm.fma.f64`` (one rounding, as the kernel's ``vfmadd``):

- a row of 6: lanes k = 0..3 ``fma(a_k, x_k, 0)``, summed ``(l0 + l2) + (l1 + l3)``, added to
  the zeroed output, then the tail ``+ fma(a_4, x_4, a_5 x_5)``;
- a row of 2: ``0 + fma(a_0, x_0, a_1 x_1)``; a row of 1: ``fma(a_0, x_0, 0)``.

Everything else is numba's plain IEEE arithmetic (no fast-math, no contraction), in the order of
the numpy form. `compiled_coo_fx(wosa)` returns the kernel only after checking it against the
numpy form of `LinearWosa` on random states and inputs, bit for bit; on any difference (another
BLAS kernel on another CPU), without numba, with ``HILSIM_VCU_COMPILED=0``, or by default in a
process whose host has not declared that it runs numba's code anyway (see `compiled_default`) it
returns None and `CooFx` keeps the numpy form: the same bits either way, so the choice is one of
CPU only. tests/control/test_coo_fx_compiled.py checks both on recorded and random inputs.
"""
from __future__ import annotations

import logging
import os

import numpy as np

from hil_sim.core.numba_jit import numba_host, numba_jit

log = logging.getLogger("ecu.control.coo_fx_compiled")

# the constants of one CooFx law in one float64 array (one argument per call): offsets
_CA, _CE, _K, _AB, _BB, _EB, _N = 0, 12, 14, 18, 54, 66, 72


def compiled_default() -> bool:
    """Whether `CooFx` runs the compiled step when its caller does not say:

    - ``HILSIM_VCU_COMPILED=1`` the compiled step, ``0`` the numpy form;
    - unset or ``auto``: the compiled step exactly when the process's host declared that it
      runs numba's code anyway (`hil_sim.core.numba_jit.numba_host`: the in-process bench,
      and so the campaign's forked runs, with the plant's compiled path on), else the numpy form
      (the 5-process bench's VCU, ``hil-sim replay``, a library user).

    Why: the compiled step saves ~0.1 s of CPU in a 12 s run, but a process that does not load
    numba anyway would pay ~0.9 s to import and start it. The rule is a declaration made before
    any node starts, never "is numba in sys.modules": that depended on which module happened
    to import numba first. The VCU's trace is the same bits either way (`self_check`)."""
    v = os.environ.get("HILSIM_VCU_COMPILED", "auto").strip().lower()
    if v in ("", "auto"):
        return numba_host()
    return v not in ("0", "no", "off", "false")


def fma(a: float, b: float, c: float) -> float:
    """a b + c with one rounding: the kernel's ``llvm.fma.f64`` (`_build_kernel`); never called
    from Python (3.11 has no math.fma)."""
    raise NotImplementedError("fma exists only in the compiled kernel")


def _row(p, i, x):
    """A 6-element row at ``p[i:i + 6]`` times ``x``: dgemv's lanes of 4, then its tail of 2."""
    l0 = fma(p[i], x[0], 0.0)
    l1 = fma(p[i + 1], x[1], 0.0)
    l2 = fma(p[i + 2], x[2], 0.0)
    l3 = fma(p[i + 3], x[3], 0.0)
    y = 0.0 + ((l0 + l2) + (l1 + l3))
    return y + fma(p[i + 4], x[4], p[i + 5] * x[5])


def _pair(p, i, a, b):
    """A 2-element row at ``p[i:i + 2]`` times (a, b): dgemv's tail of 2."""
    return 0.0 + fma(p[i], a, p[i + 1] * b)


def _step(p, x, out, wl, wr, tq):
    """One `CooFx.step` on state ``x``: the next state into ``out``, returns (F_xL, F_xR)."""
    # free_response: C A_bar x + C E_bar w; err = y* - y_free; u = K err (3.15)
    e0 = wl - (_row(p, 0, x) + fma(p[12], tq, 0.0))
    e1 = wr - (_row(p, 6, x) + fma(p[13], tq, 0.0))
    u0 = _pair(p, 14, e0, e1)
    u1 = _pair(p, 16, e0, e1)
    # predict_state: (A_bar x + B_bar u) + E_bar w (3.5)
    for r in range(6):
        out[r] = (_row(p, 18 + 6 * r, x) + _pair(p, 54 + 2 * r, u0, u1)) + fma(p[66 + r], tq, 0.0)
    return u0, u1


_KERNEL: list = []       # the compiled `_step`, once per process


def _build_kernel():
    """`_step` compiled, with `fma` as LLVM's fused multiply-add and its callees compiled."""
    import types as pytypes

    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    jit = numba_jit()

    @intrinsic
    def llvm_fma(typingctx, a, b, c):
        sig = types.float64(types.float64, types.float64, types.float64)

        def codegen(context, builder, signature, args):
            d = ir.DoubleType()
            fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
            return builder.call(fn, args)
        return sig, codegen

    glb = dict(globals())
    glb["fma"] = llvm_fma
    for name in ("_row", "_pair", "_step"):
        src = globals()[name]
        glb[name] = jit(pytypes.FunctionType(src.__code__, glb, src.__name__, src.__defaults__))
    return glb["_step"]


def pack(wosa) -> np.ndarray | None:
    """The constants of ``wosa`` (a `LinearWosa` of CooFx's shapes) as the kernel's array, or
    None when its shapes are not those (2 outputs, 2 inputs, 1 exogenous input, 6 states)."""
    if (wosa._CA.shape != (2, 6) or wosa._CE is None or wosa._CE.shape != (2, 1) or wosa.K.shape != (2, 2)
            or wosa.A_bar.shape != (6, 6) or wosa.B_bar.shape != (6, 2) or wosa.E_bar.shape != (6, 1)):
        return None
    p = np.concatenate([np.ascontiguousarray(m, dtype=np.float64).ravel()
                        for m in (wosa._CA, wosa._CE, wosa.K, wosa.A_bar, wosa.B_bar, wosa.E_bar)])
    assert p.shape == (_N,)
    return p


def numpy_step(wosa, x, wl: float, wr: float, tq: float):
    """`CooFx.step`'s numpy form (the reference): (next state, u)."""
    w = np.array([tq])
    u = wosa.control(x, np.array([wl, wr]), w)
    return wosa.predict_state(x, u, w), u


def self_check(kernel, p, wosa, n: int = 300, seed: int = 12) -> bool:
    """The kernel against `numpy_step` on ``n`` random states and inputs of the magnitudes the VCU
    sees (speeds to 100 m/s, wheel speeds to 300 rad/s, torques to 300 N m, shaft twists), bit for
    bit; False on the first difference."""
    rng = np.random.default_rng(seed)
    out = np.empty(6)
    scale = np.array([60.0, 600.0, 0.05, 0.05, 300.0, 300.0])
    for k in range(n):
        x = rng.standard_normal(6) * scale * (10.0 ** rng.uniform(-3.0, 0.3))
        wl, wr = (float(v) for v in rng.standard_normal(2) * 200.0)
        tq = float(rng.standard_normal() * 200.0)
        ref_x, ref_u = numpy_step(wosa, x, wl, wr, tq)
        u = kernel(p, x, out, wl, wr, tq)
        # bit for bit: the bytes, so that -0.0 against 0.0 (equal as floats) is a difference too
        if np.array(u, dtype=float).tobytes() != np.asarray(ref_u, dtype=float).tobytes() \
                or out.tobytes() != np.asarray(ref_x, dtype=float).tobytes():
            return False
    return True


_CHECKED: dict = {}      # constants (bytes) -> the kernel's self_check on them, once per process


def compiled_coo_fx(wosa, compiled: bool | None = None):
    """``(kernel, constants)`` for a `LinearWosa` of CooFx's shapes when the compiled step is on
    (``compiled``; None: `compiled_default`), numba loads and the kernel passes `self_check` on
    these constants; else None."""
    if compiled is None:
        compiled = compiled_default()
    if not compiled:
        return None
    p = pack(wosa)
    if p is None:
        return None
    key = p.tobytes()
    ok = _CHECKED.get(key)
    if ok is None:
        # numba compiles the kernel at its first call, inside the check: an import, typing,
        # lowering or cache error there is a numpy step, not a VCU that cannot be built
        try:
            if not _KERNEL:
                _KERNEL.append(_build_kernel())
            ok = self_check(_KERNEL[0], p, wosa)
        except Exception as exc:  # noqa: BLE001 - any failure of the compiled path: the numpy form
            log.warning("CooFx: compiled step unavailable (%s: %s); the numpy form runs", type(exc).__name__, exc)
            ok = False
        _CHECKED[key] = ok
    return (_KERNEL[0], p) if ok else None
