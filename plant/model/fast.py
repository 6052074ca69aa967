"""The vehicle derivative of vehicle.py, inlined for speed (the plant's hot path).

`make_derivative(p)` binds every parameter to a local constant and returns
`deriv(s, u) -> tuple` computing exactly the equations of body.py, tyre.py and eawd.py as
composed in vehicle.py (same state layout, same input tuple), without function calls or
attribute look-ups: ~3x faster in CPython. tests/plant/test_fast.py checks it against
vehicle.derivative on random states to round-off, so the readable model stays the reference.

`make_stepper(compiled=True)` (the default) compiles the same derivative and the RK2 loop
with numba (cached on disk: first use in a cache compiles for ~10-20 s), the plant's fast
path in both bench modes: the same operations in the same order, checked against the
Python path and the reference model (tests/plant/test_fast.py).
"""
from __future__ import annotations

import os
from math import atan, cos, sin, sqrt, tanh

import numpy as np

from hil_sim.core.numba_jit import numba_jit

N_STATE = 32          # the state layout of plant/model/vehicle.py


def _constants(p) -> tuple[tuple, tuple]:
    """Every parameter the equations use, derived once: (body and eAWD, tyre) constants."""
    bp, tp, ep, tm, tvm = p.body, p.tyre, p.eawd, p.traction_motor, p.tv_motor
    m = bp.mass_kg
    jz = bp.yaw_inertia_kg_m2
    a = bp.cg_to_front_axle_m
    b = bp.cg_to_rear_axle_m
    L = a + b
    ht = 0.5 * bp.track_m
    mg = m * bp.gravity_m_s2
    fz_f0 = 0.5 * mg * b / L
    fz_r0 = 0.5 * mg * a / L
    k_long = 0.5 * m * bp.cg_height_m / L
    k_lat = m * bp.cg_height_m / bp.track_m
    sh_f = bp.roll_stiffness_front_share
    k_drag = 0.5 * bp.air_density_kg_m3 * bp.drag_area_m2
    f_rr = bp.rolling_resistance
    inv_v_rr = 1.0 / bp.rolling_resistance_speed_m_s
    inv_tau_lt = 1.0 / bp.load_transfer_time_constant_s

    rw = tp.radius_m
    fz0 = tp.nominal_load_n
    inv_fz0 = 1.0 / fz0
    p_mu = tp.peak_mu_load_sensitivity
    ckx = tp.long_stiffness_per_load
    p_kx = tp.long_stiffness_load_sens
    inv_pky = 1.0 / (tp.cornering_stiffness_peak_load_factor * fz0)
    cx, ex, xpx = tp.long_shape_c, tp.long_curvature_e, tp.long_peak_x
    cy, ey, xpy = tp.lat_shape_c, tp.lat_curvature_e, tp.lat_peak_x
    inv_xcx = 1.0 / (xpx * cx)
    inv_xcy = 1.0 / (xpy * cy)
    cky_f, cky_r = tp.c_ky_front_n_rad, tp.c_ky_rear_n_rad
    sigma_x = tp.long_relaxation_length_m
    inv_sx = 1.0 / sigma_x
    inv_sy = 1.0 / tp.lat_relaxation_length_m
    v_floor = tp.slip_floor_speed_m_s
    tau_x = tp.long_slip_damping_time_s
    t_min = tp.long_relaxation_min_time_s
    xcx = xpx * cx
    tau_y0 = tp.lat_slip_damping_time_s
    inv_v_fade = 1.0 / tp.lat_slip_damping_fade_speed_m_s

    k_s = ep.rho / (1.0 + ep.rho)
    inv_g = 1.0 / ep.tv_ratio
    kk = ep.half_shaft_stiffness_nm_rad
    bb = ep.half_shaft_damping_nms_rad
    inv_jw = 1.0 / ep.wheel_inertia_kg_m2
    inv_jt = 1.0 / tm.inertia_kg_m2
    inv_jv = 1.0 / tvm.inertia_kg_m2
    motors = []
    for mp in (tm, tvm):
        motors.append((mp.max_torque_nm, mp.max_power_w, 0.95 * mp.max_speed_rad_s, mp.max_speed_rad_s,
                       1.0 / (0.05 * mp.max_speed_rad_s), 1.0 / mp.torque_time_constant_s))
    (t_max_t, p_max_t, wf_t, wm_t, inv_fw_t, inv_tc_t), (t_max_v, p_max_v, wf_v, wm_v, inv_fw_v, inv_tc_v) = motors

    return (k_long, k_lat, sh_f, fz_f0, fz_r0, ht, a, b, cky_f, cky_r, k_s, inv_g, kk, bb, t_max_t, p_max_t,
     wf_t, wm_t, inv_fw_t, t_max_v, p_max_v, wf_v, wm_v, inv_fw_v, k_drag, f_rr, inv_v_rr, m, jz,
     inv_tau_lt, inv_jt, inv_jv, inv_jw, rw, inv_tc_t, inv_tc_v), (rw, v_floor, inv_sx, inv_sy, inv_v_fade,
     tau_x, tau_y0, fz0, inv_fz0, p_mu, ckx, p_kx, inv_pky, inv_xcx, inv_xcy, xpx, xpy, cx, ex, cy, ey,
     sigma_x, t_min, xcx)


def _lim(w, t_max, p_max, wf, wm, inv_fw):
    if w < 0.0:
        w = -w
    limit = t_max
    if w * limit > p_max:
        limit = p_max / w
    if w > wf:
        f = (wm - w) * inv_fw
        limit *= f if f > 0.0 else 0.0
    return limit


def _corner(kappa, tana, omega, vxw, vyw, fz, mu, cky, tc):
    """slip derivatives and wheel-plane forces of one corner (tyre.py); ``tc``: the tyre constants of `_constants`."""
    (rw, v_floor, inv_sx, inv_sy, inv_v_fade, tau_x, tau_y0, fz0, inv_fz0, p_mu, ckx, p_kx, inv_pky,
     inv_xcx, inv_xcy, xpx, xpy, cx, ex, cy, ey, sigma_x, t_min, xcx) = tc
    speed = vxw if vxw >= 0.0 else -vxw
    vs = speed if speed > v_floor else v_floor
    drive = omega * rw - vxw - vs * kappa
    da = (-vyw - vs * tana) * inv_sy
    if fz <= 1.0 or mu <= 0.0:
        return drive * inv_sx, da, 0.0, 0.0
    dfz = (fz - fz0) * inv_fz0
    d = mu * (1.0 + p_mu * dfz) * fz
    kx = fz * ckx * (1.0 + p_kx * dfz)
    # sliding limit of the tread deflection (tyre.slip_derivatives)
    s_pk = xcx * d / kx
    ak = kappa if kappa >= 0.0 else -kappa
    if s_pk < ak:
        sig = sigma_x * s_pk / ak
        fl = vs * t_min
        dk = drive / (sig if sig > fl else fl)
    else:
        dk = drive * inv_sx
    fade = 1.0 - speed * inv_v_fade
    k_eff = kappa + tau_x * drive * inv_sx
    a_eff = tana + (tau_y0 * fade * da if fade > 0.0 else 0.0)
    ky = cky * sin(2.0 * atan(fz * inv_pky))
    inv_d = 1.0 / d
    uu = k_eff * kx * inv_xcx * inv_d
    vv = a_eff * ky * inv_xcy * inv_d
    q = sqrt(uu * uu + vv * vv)
    if q < 1e-9:
        return dk, da, kx * k_eff, ky * a_eff
    x = q * xpx
    y = q * xpy
    inv_q = 1.0 / q
    return (dk, da, d * sin(cx * atan(x - ex * (x - atan(x)))) * uu * inv_q,
            d * sin(cy * atan(y - ey * (y - atan(y)))) * vv * inv_q)


def _deriv(s, u, bc, tc):
    """The derivative of state ``s`` at input ``u`` (``bc``, ``tc``: `_constants`)."""
    (k_long, k_lat, sh_f, fz_f0, fz_r0, ht, a, b, cky_f, cky_r, k_s, inv_g, kk, bb, t_max_t, p_max_t, wf_t,
     wm_t, inv_fw_t, t_max_v, p_max_v, wf_v, wm_v, inv_fw_v, k_drag, f_rr, inv_v_rr, m, jz, inv_tau_lt,
     inv_jt, inv_jv, inv_jw, rw, inv_tc_t, inv_tc_v) = bc
    (_x, _y, psi, vx, vy, r, ax_lt, ay_lt,
     wt_f, wv_f, thl_f, thr_f, wl_f, wr_f, tt_f, tv_f,
     wt_r, wv_r, thl_r, thr_r, wl_r, wr_r, tt_r, tv_r,
     k_fl, k_fr, k_rl, k_rr, a_fl, a_fr, a_rl, a_rr) = s
    delta, ct_f, cv_f, ct_r, cv_r, mu_fl, mu_fr, mu_rl, mu_rr = u
    # wheel loads (body.wheel_loads)
    d_long = k_long * ax_lt
    d_lat = k_lat * ay_lt
    d_lat_f = sh_f * d_lat
    d_lat_r = d_lat - d_lat_f
    fz_fl = fz_f0 - d_long - d_lat_f
    fz_fr = fz_f0 - d_long + d_lat_f
    fz_rl = fz_r0 + d_long - d_lat_r
    fz_rr = fz_r0 + d_long + d_lat_r
    if fz_fl < 0.0:
        fz_fl = 0.0
    if fz_fr < 0.0:
        fz_fr = 0.0
    if fz_rl < 0.0:
        fz_rl = 0.0
    if fz_rr < 0.0:
        fz_rr = 0.0
    # wheel velocities (body.wheel_velocities)
    vx_l = vx - r * ht
    vx_r = vx + r * ht
    vy_f = vy + r * a
    vy_r = vy - r * b
    c = cos(delta)
    sd = sin(delta)
    vxw_fl = vx_l * c + vy_f * sd
    vxw_fr = vx_r * c + vy_f * sd
    dk_fl, da_fl, fx_fl, fy_fl = _corner(k_fl, a_fl, wl_f, vxw_fl, -vx_l * sd + vy_f * c, fz_fl, mu_fl, cky_f, tc)
    dk_fr, da_fr, fx_fr, fy_fr = _corner(k_fr, a_fr, wr_f, vxw_fr, -vx_r * sd + vy_f * c, fz_fr, mu_fr, cky_f, tc)
    dk_rl, da_rl, fx_rl, fy_rl = _corner(k_rl, a_rl, wl_r, vx_l, vy_r, fz_rl, mu_rl, cky_r, tc)
    dk_rr, da_rr, fx_rr, fy_rr = _corner(k_rr, a_rr, wr_r, vx_r, vy_r, fz_rr, mu_rr, cky_r, tc)
    # eAWD front (2.11)-(2.16)
    ring = wv_f * inv_g
    dthl_f = k_s * wt_f + ring - wl_f   # (2.13)*, sign decision: eawd.py
    dthr_f = k_s * wt_f - ring - wr_f   # (2.14)*
    tl_f = kk * thl_f + bb * dthl_f
    tr_f = kk * thr_f + bb * dthr_f
    ring = wv_r * inv_g
    dthl_r = k_s * wt_r + ring - wl_r
    dthr_r = k_s * wt_r - ring - wr_r
    tl_r = kk * thl_r + bb * dthl_r
    tr_r = kk * thr_r + bb * dthr_r
    # motor torque response (eawd.motor_torque_derivative)
    l = _lim(wt_f, t_max_t, p_max_t, wf_t, wm_t, inv_fw_t)
    tgt_tf = l if ct_f > l else (-l if ct_f < -l else ct_f)
    l = _lim(wv_f, t_max_v, p_max_v, wf_v, wm_v, inv_fw_v)
    tgt_vf = l if cv_f > l else (-l if cv_f < -l else cv_f)
    l = _lim(wt_r, t_max_t, p_max_t, wf_t, wm_t, inv_fw_t)
    tgt_tr = l if ct_r > l else (-l if ct_r < -l else ct_r)
    l = _lim(wv_r, t_max_v, p_max_v, wf_v, wm_v, inv_fw_v)
    tgt_vr = l if cv_r > l else (-l if cv_r < -l else cv_r)
    # body (body.body_derivative)
    bx_fl = fx_fl * c - fy_fl * sd
    by_fl = fx_fl * sd + fy_fl * c
    bx_fr = fx_fr * c - fy_fr * sd
    by_fr = fx_fr * sd + fy_fr * c
    drag = k_drag * vx * (vx if vx >= 0.0 else -vx)
    roll = f_rr * (fz_fl * tanh(vxw_fl * inv_v_rr) + fz_fr * tanh(vxw_fr * inv_v_rr)
                   + fz_rl * tanh(vx_l * inv_v_rr) + fz_rr * tanh(vx_r * inv_v_rr))
    ax = (bx_fl + bx_fr + fx_rl + fx_rr - drag - roll) / m
    ay = (by_fl + by_fr + fy_rl + fy_rr) / m
    mz = a * (by_fl + by_fr) - b * (fy_rl + fy_rr) + ht * (bx_fr + fx_rr - bx_fl - fx_rl)
    cp = cos(psi)
    sp = sin(psi)
    return (vx * cp - vy * sp, vx * sp + vy * cp, r, ax + r * vy, ay - r * vx, mz / jz,
            (ax - ax_lt) * inv_tau_lt, (ay - ay_lt) * inv_tau_lt,
            (tt_f - k_s * (tl_f + tr_f)) * inv_jt, (tv_f - (tl_f - tr_f) * inv_g) * inv_jv,
            dthl_f, dthr_f, (tl_f - rw * fx_fl) * inv_jw, (tr_f - rw * fx_fr) * inv_jw,
            (tgt_tf - tt_f) * inv_tc_t, (tgt_vf - tv_f) * inv_tc_v,
            (tt_r - k_s * (tl_r + tr_r)) * inv_jt, (tv_r - (tl_r - tr_r) * inv_g) * inv_jv,
            dthl_r, dthr_r, (tl_r - rw * fx_rl) * inv_jw, (tr_r - rw * fx_rr) * inv_jw,
            (tgt_tr - tt_r) * inv_tc_t, (tgt_vr - tv_r) * inv_tc_v,
            dk_fl, dk_fr, dk_rl, dk_rr, da_fl, da_fr, da_rl, da_rr)


def make_derivative(p):
    """`deriv(s, u) -> tuple` with the parameters of ``p`` bound (plain Python)."""
    bc, tc = _constants(p)

    def deriv(s, u):
        return _deriv(s, u, bc, tc)
    return deriv



def compiled_default() -> bool:
    """Whether the plant uses the compiled path: yes unless ``HILSIM_PLANT_COMPILED=0``."""
    return os.environ.get("HILSIM_PLANT_COMPILED", "1").strip().lower() not in ("0", "no", "off", "false")


def _rk2_run(s, u, n, h, bc, tc):
    """``n`` Heun steps of size ``h`` on an array state (the compiled loop)."""
    hh = 0.5 * h
    x = s.copy()
    y = np.empty(N_STATE)
    for _ in range(n):
        k1 = _deriv(x, u, bc, tc)
        for i in range(N_STATE):
            y[i] = x[i] + h * k1[i]
        k2 = _deriv(y, u, bc, tc)
        for i in range(N_STATE):
            x[i] = x[i] + hh * (k1[i] + k2[i])
    return x


def _rk2_rows(s, us, n, h, bc, tc):
    """`_rk2_run` of ``n`` steps with each row of ``us`` in turn, the state carried over: one
    call for several outer steps, each with its own input (`_rk2_run` itself, so the same
    numbers as one `_rk2_run` call per row)."""
    x = s.copy()
    for j in range(us.shape[0]):
        x = _rk2_run(x, us[j], n, h, bc, tc)
    return x


def _rk4_run(s, u, n, h, bc, tc):
    """``n`` classical Runge-Kutta steps of size ``h`` on an array state (the compiled loop)."""
    hh = 0.5 * h
    h6 = h / 6.0
    x = s.copy()
    y = np.empty(N_STATE)
    for _ in range(n):
        k1 = _deriv(x, u, bc, tc)
        for i in range(N_STATE):
            y[i] = x[i] + hh * k1[i]
        k2 = _deriv(y, u, bc, tc)
        for i in range(N_STATE):
            y[i] = x[i] + hh * k2[i]
        k3 = _deriv(y, u, bc, tc)
        for i in range(N_STATE):
            y[i] = x[i] + h * k3[i]
        k4 = _deriv(y, u, bc, tc)
        for i in range(N_STATE):
            x[i] = x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
    return x


def _rk4_rows(s, us, n, h, bc, tc):
    """`_rk4_run` of ``n`` steps with each row of ``us`` in turn (see `_rk2_rows`)."""
    x = s.copy()
    for j in range(us.shape[0]):
        x = _rk4_run(x, us[j], n, h, bc, tc)
    return x


_COMPILED: dict = {}


def _compiled(name: str):
    """The numba-compiled twin of this module's function ``name``: the same code object, with
    the module's globals except that the functions it calls are their compiled twins."""
    fn = _COMPILED.get(name)
    if fn is None:
        import types

        jit = numba_jit()
        glb = dict(globals())
        for callee in _CALLS.get(name, ()):
            glb[callee] = _compiled(callee)
        src = globals()[name]
        fn = _COMPILED[name] = jit(types.FunctionType(src.__code__, glb, src.__name__, src.__defaults__))
    return fn


_CALLS = {"_corner": (), "_lim": (), "_deriv": ("_corner", "_lim"), "_rk2_run": ("_deriv",),
          "_rk4_run": ("_deriv",), "_rk2_rows": ("_rk2_run",), "_rk4_rows": ("_rk4_run",)}


def _compiled_stepper(p, method: str, n_sub: int, h: float):
    """`make_stepper`'s loop and `_deriv`, compiled with numba: the same operations in the same
    order (tests/plant/test_fast.py checks it against the Python path and the reference model)."""
    if method not in ("rk2", "rk4"):
        raise ValueError(f"unknown integration method {method!r} (expected rk2 or rk4)")
    run = _compiled(f"_{method}_run")
    array, f64 = np.array, np.float64
    bc, tc = (array(c, dtype=f64) for c in _constants(p))      # arrays: no unboxing per call

    def advance(s, u, n_steps=1):
        return run(array(s, dtype=f64), array(u, dtype=f64), n_steps * n_sub, h, bc, tc).tolist()

    def on_arrays(x, u, n_steps=1):
        """`advance` on float64 arrays (state ``x``, inputs ``u``): a new state array, no list
        conversion (the same compiled loop, so the same numbers as `advance`)."""
        return run(x, u, n_steps * n_sub, h, bc, tc)

    def on_rows(x, us):
        """One outer step per row of ``us`` (float64, one input a row), in turn: the state after
        them, as `on_arrays` called once a row gives it (the same compiled loop body)."""
        return rows(x, us, n_sub, h, bc, tc)
    advance.on_arrays = on_arrays
    advance.on_rows = on_rows
    # load the compiled code now (from numba's cache, or compile it), not at the first step, which
    # on the bench comes after the first tick: a car at rest on mu 1, result discarded
    run(np.zeros(N_STATE), array((0.0,) * 5 + (1.0,) * 4, dtype=f64), 1, h, bc, tc)
    rows = _compiled(f"_{method}_rows")
    rows(np.zeros(N_STATE), array([(0.0,) * 5 + (1.0,) * 4], dtype=f64), 1, h, bc, tc)
    return advance


def make_stepper(p, method: str | None = None, substeps: int | None = None, compiled: bool | None = None):
    """`advance(s, u, n_steps) -> s`: n outer steps of the data file's size with the inlined
    derivative (Heun RK2 by default; see plant/integrator.py for the choice). ``compiled``
    (default: `compiled_default`): the same loop compiled with numba (~10x faster per step);
    its `advance.on_arrays(x, u, n_steps)` takes and returns float64 arrays (plant/sim.py
    keeps the state as an array between steps: no list <-> array conversion per step)."""
    ip = p.integrator
    method = method or ip.method
    n_sub = substeps or ip.substeps
    h = ip.outer_step_s / n_sub
    if compiled is None:
        compiled = compiled_default()
    if compiled:
        return _compiled_stepper(p, method, n_sub, h)
    hh = 0.5 * h
    deriv = make_derivative(p)
    if method == "rk2":
        def advance(s, u, n_steps=1):
            for _ in range(n_steps * n_sub):
                k1 = deriv(s, u)
                k2 = deriv([a + h * b for a, b in zip(s, k1)], u)
                s = [a + hh * (b + c) for a, b, c in zip(s, k1, k2)]
            return s
    elif method == "rk4":
        h6 = h / 6.0

        def advance(s, u, n_steps=1):
            for _ in range(n_steps * n_sub):
                k1 = deriv(s, u)
                k2 = deriv([a + hh * b for a, b in zip(s, k1)], u)
                k3 = deriv([a + hh * b for a, b in zip(s, k2)], u)
                k4 = deriv([a + h * b for a, b in zip(s, k3)], u)
                s = [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
            return s
    else:
        raise ValueError(f"unknown integration method {method!r} (expected rk2 or rk4)")
    return advance
