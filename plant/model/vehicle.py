"""The whole vehicle: body (body.py) + four tyres (tyre.py) + two eAWD units (eawd.py).

State vector (flat list of floats, SI), index constants below:

    0 x_m  1 y_m  2 yaw_rad  3 vx_m_s  4 vy_m_s  5 yaw_rate_rad_s
    6 ax_lt_m_s2  7 ay_lt_m_s2           low-passed accelerations for the load transfer
    8..15  front axle: w_trac, w_tv, th_hsl, th_hsr, w_wl, w_wr, tq_trac, tq_tv
    16..23 rear axle:  same
    24..27 kappa_fl, kappa_fr, kappa_rl, kappa_rr   transient slip ratios
    28..31 tana_fl, tana_fr, tana_rl, tana_rr       transient tan(slip angle)

Input tuple u: (delta_front_rad, trac_cmd_f_nm, tv_cmd_f_nm, trac_cmd_r_nm, tv_cmd_r_nm,
                mu_fl, mu_fr, mu_rl, mu_rr), held over one 1 ms step.

`derivative(s, u, p)` is the hot path (plain-float scalar math); `outputs(s, u, p)` evaluates
the same equations once more and returns every intermediate quantity by name (truth, sensors).
"""
from __future__ import annotations

from math import atan2, cos, sin

from plant.model.body import body_derivative, resistance_forces, wheel_loads, wheel_velocities
from plant.model.eawd import eawd_derivative, motor_torque_derivative, motor_torque_limit_nm
from plant.model.tyre import long_peak_slip, slip_derivatives, slip_ratio, tyre_forces

N_STATE = 32
X, Y, YAW, VX, VY, R, AX_LT, AY_LT = range(8)
AXLE_F, AXLE_R = 8, 16          # offsets of the axle blocks
W_TRAC, W_TV, TH_L, TH_R, W_WL, W_WR, TQ_TRAC, TQ_TV = range(8)   # within an axle block
KAPPA = 24                      # 24..27
TANA = 28                       # 28..31
WHEELS = ("fl", "fr", "rl", "rr")

STATE_NAMES = (
    ["x_m", "y_m", "yaw_rad", "vx_m_s", "vy_m_s", "yaw_rate_rad_s", "ax_lt_m_s2", "ay_lt_m_s2"]
    + [f"{n}_{ax}" for ax in ("f", "r") for n in
       ("trac_speed_rad_s", "tv_speed_rad_s", "hs_twist_l_rad", "hs_twist_r_rad",
        "wheel_speed_l_rad_s", "wheel_speed_r_rad_s", "trac_torque_nm", "tv_torque_nm")]
    + [f"kappa_{w}" for w in WHEELS] + [f"tan_alpha_{w}" for w in WHEELS]
)


_WHEEL_KEYS = tuple((f"fx_{w}_n", f"fy_{w}_n", f"fz_{w}_n", f"slip_ratio_{w}", f"slip_angle_{w}_rad", f"mu_{w}",
                     f"wheel_speed_{w}_rad_s", f"half_shaft_torque_{w}_nm", f"wheel_vx_{w}_m_s") for w in WHEELS)
_AXLE_KEYS = tuple((f"trac_torque_{a}_nm", f"tv_torque_{a}_nm", f"trac_speed_{a}_rad_s", f"tv_speed_{a}_rad_s",
                    f"trac_torque_limit_{a}_nm", f"tv_torque_limit_{a}_nm") for a in ("f", "r"))


def initial_state(p, speed_m_s: float = 0.0, x_m: float = 0.0, y_m: float = 0.0, yaw_rad: float = 0.0) -> list:
    """Straight-line free rolling at speed_m_s: wheels at v/R, motors at the kinematic speeds
    (2.13)/(2.14) with zero twist, zero slip, zero torques."""
    s = [0.0] * N_STATE
    s[X], s[Y], s[YAW], s[VX] = x_m, y_m, yaw_rad, speed_m_s
    w = speed_m_s / p.tyre.radius_m
    for base in (AXLE_F, AXLE_R):
        s[base + W_WL] = s[base + W_WR] = w
        s[base + W_TRAC] = w / p.eawd.sun_to_carrier
    return s


def _evaluate(s, u, p, want_outputs: bool):
    """The vehicle's equations at (s, u), behind both entries: ``want_outputs`` False, the
    derivative (`derivative`: every entry of d state / dt, a list); True, the named
    intermediate quantities (`outputs`, a dict) and no derivative: that path skips what only
    the derivative needs (the motors' torque response, the body's rates, the load-transfer
    lags), so it returns nothing a caller could integrate."""
    bp = p.body
    tp = p.tyre
    ep = p.eawd
    tm = p.traction_motor
    tvm = p.tv_motor
    rw = tp.radius_m
    delta = u[0]
    vx = s[3]
    vy = s[4]
    r = s[5]

    fz = wheel_loads(s[6], s[7], bp)
    vw = wheel_velocities(vx, vy, r, delta, bp)
    vx_w = (vw[0], vw[2], vw[4], vw[6])
    vy_w = (vw[1], vw[3], vw[5], vw[7])
    omega = (s[12], s[13], s[20], s[21])
    c_ky = (tp.c_ky_front_n_rad, tp.c_ky_front_n_rad, tp.c_ky_rear_n_rad, tp.c_ky_rear_n_rad)

    d = [0.0] * N_STATE
    fxw = [0.0, 0.0, 0.0, 0.0]
    fyw = [0.0, 0.0, 0.0, 0.0]
    for i in range(4):
        dk, da, k_eff, a_eff = slip_derivatives(s[24 + i], s[28 + i], omega[i], vx_w[i], vy_w[i], tp,
                                                long_peak_slip(fz[i], u[5 + i], tp))
        d[24 + i] = dk
        d[28 + i] = da
        fxw[i], fyw[i] = tyre_forces(k_eff, a_eff, fz[i], u[5 + i], c_ky[i], tp)

    # eAWD units (2.11)-(2.16) and motor torque response
    hs = [0.0, 0.0, 0.0, 0.0]
    for j, base in enumerate((8, 16)):
        res = eawd_derivative(s[base], s[base + 1], s[base + 2], s[base + 3], s[base + 4], s[base + 5],
                              s[base + 6], s[base + 7], fxw[2 * j], fxw[2 * j + 1],
                              ep, tm.inertia_kg_m2, tvm.inertia_kg_m2, rw)
        d[base] = res[0]
        d[base + 1] = res[1]
        d[base + 2] = res[2]
        d[base + 3] = res[3]
        d[base + 4] = res[4]
        d[base + 5] = res[5]
        hs[2 * j] = res[6]
        hs[2 * j + 1] = res[7]
        if not want_outputs:     # the motors' torque response: in the derivative only, no output reads it
            d[base + 6] = motor_torque_derivative(s[base + 6], u[1 + 2 * j], s[base], tm)
            d[base + 7] = motor_torque_derivative(s[base + 7], u[2 + 2 * j], s[base + 1], tvm)

    # tyre forces into body axes (front wheels steered by delta)
    c = cos(delta)
    sd = sin(delta)
    fx_fl = fxw[0] * c - fyw[0] * sd
    fy_fl = fxw[0] * sd + fyw[0] * c
    fx_fr = fxw[1] * c - fyw[1] * sd
    fy_fr = fxw[1] * sd + fyw[1] * c
    fx_rl, fy_rl, fx_rr, fy_rr = fxw[2], fyw[2], fxw[3], fyw[3]
    drag, roll = resistance_forces(vx, vx_w, fz, bp)
    fx_sum = fx_fl + fx_fr + fx_rl + fx_rr - drag - roll
    fy_sum = fy_fl + fy_fr + fy_rl + fy_rr
    ht = 0.5 * bp.track_m
    mz = (bp.cg_to_front_axle_m * (fy_fl + fy_fr) - bp.cg_to_rear_axle_m * (fy_rl + fy_rr)
          + ht * (fx_fr + fx_rr - fx_fl - fx_rl))
    db = body_derivative(s[2], vx, vy, r, fx_sum, fy_sum, mz, bp)
    if not want_outputs:
        d[0], d[1], d[2], d[3], d[4], d[5] = db[0], db[1], db[2], db[3], db[4], db[5]
        tau = bp.load_transfer_time_constant_s
        d[6] = (db[6] - s[6]) / tau
        d[7] = (db[7] - s[7]) / tau
        return d

    floor = tp.slip_floor_speed_m_s
    out = {
        "ax_m_s2": db[6], "ay_m_s2": db[7],
        "beta_rad": atan2(vy, vx) if abs(vx) > 0.1 else 0.0,
        "delta_front_rad": delta,
        "drag_n": drag, "rolling_resistance_n": roll, "yaw_moment_tyres_nm": mz,
        "fx_total_n": fx_fl + fx_fr + fx_rl + fx_rr,
        "slip_angle_front_rad": 0.5 * (atan2(-vy_w[0], abs(vx_w[0]) + 1e-9) + atan2(-vy_w[1], abs(vx_w[1]) + 1e-9))
        if abs(vx) > 0.1 else 0.0,
        "slip_angle_rear_rad": 0.5 * (atan2(-vy_w[2], abs(vx_w[2]) + 1e-9) + atan2(-vy_w[3], abs(vx_w[3]) + 1e-9))
        if abs(vx) > 0.1 else 0.0,
    }
    for i in range(4):
        kfx, kfy, kfz, ksr, ksa, kmu, kws, khs, kvx = _WHEEL_KEYS[i]
        out[kfx] = fxw[i]            # wheel plane (the force the eAWD model sees)
        out[kfy] = fyw[i]
        out[kfz] = fz[i]
        out[ksr] = slip_ratio(omega[i], vx_w[i], rw, floor)
        out[ksa] = atan2(-vy_w[i], abs(vx_w[i])) if abs(vx_w[i]) > 0.1 else 0.0
        out[kmu] = u[5 + i]
        out[kws] = omega[i]
        out[khs] = hs[i]
        out[kvx] = vx_w[i]
    for j in range(2):
        base = 8 + 8 * j
        ktt, ktv, kst, ksv, klt, klv = _AXLE_KEYS[j]
        out[ktt] = s[base + 6]
        out[ktv] = s[base + 7]
        out[kst] = s[base]
        out[ksv] = s[base + 1]
        out[klt] = motor_torque_limit_nm(s[base], tm)
        out[klv] = motor_torque_limit_nm(s[base + 1], tvm)
    out["ftv_front_n"] = fxw[0] - fxw[1]      # F_TV = F_xL - F_xR (5.33)
    out["ftv_rear_n"] = fxw[2] - fxw[3]
    return out            # d stays local here: its slip and eAWD entries only, no derivative


def derivative(s, u, p) -> list:
    """d state / dt for state s, input u, parameters p (the plant's hot path)."""
    return _evaluate(s, u, p, False)


def outputs(s, u, p) -> dict:
    """Named intermediate quantities (forces, loads, slips, accelerations) at (s, u)."""
    return _evaluate(s, u, p, True)
