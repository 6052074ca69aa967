"""Closed-loop launch on mu = 0.3 through VcuController (4.8.2): slip limiting works.

A small two-axle longitudinal plant lives here (not the bench's plant): lumped
wheels per axle with motor inertia reflected, quasi-static load transfer, a
Magic-Formula tyre (peak at slip 0.18), the inner torque loop as a 20 ms lag
and the power limit. The pedal asks about 8000 N (section 4.8.2, docs/vehicle.md
`launch-low-mu`). Slip here is the SAE form (R w - Vx)/max(Vx, 1 m/s).
"""
import math

import numpy as np
import pytest

from ecu.control.calibration import load_calibration
from ecu.vcu.control import VcuController, VcuOptions
from ecu.vcu.state import AxleFeedback, VcuInputs
from hil_sim.core.config import replace


def _mf(s, mu, fz, B=10.0, C=1.9, E=0.97):
    bs = B * s
    return mu * fz * math.sin(C * math.atan(bs - E * (bs - math.atan(bs))))


def launch(cal, mu=0.3, pedal_pct=66.0, t_end_s=4.0, slip_control=True):
    vcu = VcuController(cal, VcuOptions(slip_control=slip_control), lateral=None)
    v = cal.vehicle
    m, g, L, h = v.mass_kg, v.gravity_m_s2, v.wheelbase_m, v.cg_height_m
    a, b, r = v.cg_to_front_axle_m, v.cg_to_rear_axle_m, v.wheel_radius_m
    n = cal.drivetrain.sun_to_carrier
    J = 2 * cal.drivetrain.wheel_inertia_kg_m2 + cal.drivetrain.trac_motor_inertia_kg_m2 / n ** 2
    V, ax = 0.0, 0.0
    w = {"F": 0.0, "R": 0.0}
    T = {"F": 0.0, "R": 0.0}
    req = {"F": 0.0, "R": 0.0}
    dt, lag = 0.001, 0.02
    rows = []
    for k in range(int(t_end_s / dt)):
        if k % 10 == 0:
            inp = VcuInputs(t_s=k * dt, pedal_pct=pedal_pct, pedal_valid=True, ax_m_s2=ax, imu_valid=True,
                            sas_valid=True)
            for x in "FR":
                inp.axle[x] = AxleFeedback(trac_torque_act_nm=T[x] * n, inv_valid=True, inv_state=1,
                                           mcu_valid=True, mcu_mode=1, avail_trac_torque_nm=250.0,
                                           wheel_speed_l_rad_s=w[x], wheel_speed_r_rad_s=w[x], esc_valid=True,
                                           trac_speed_rad_s=w[x] / n)
            out = vcu.step(inp)
            req = {x: out.axle[x].trac_force_target_n for x in "FR"}
        fz = {"F": m * g * b / L - m * ax * h / L, "R": m * g * a / L + m * ax * h / L}
        f_tot, slip = 0.0, {}
        for x in "FR":
            T[x] += dt / lag * (req[x] * r - T[x])
            t_max = 250.0 / n * min(1.0, 65000.0 / max(abs(w[x] / n), 1e-3) / 250.0)
            T[x] = max(-t_max, min(t_max, T[x]))
            slip[x] = (r * w[x] - V) / max(abs(V), 1.0)
            f = _mf((r * w[x] - V) / max(abs(V), 0.5), mu, fz[x])
            w[x] += dt * (T[x] - r * f) / J
            f_tot += f
        ax = f_tot / m
        V += dt * ax
        rows.append((k * dt, V, f_tot, slip["F"], slip["R"], out.vx_est_m_s, out.slip_ctrl_active))
    return np.array(rows)


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


def test_low_mu_launch_with_slip_limiting(cal):
    log = launch(cal)
    t, V, F, sf, sr, vx_est = log[:, 0], log[:, 1], log[:, 2], log[:, 3], log[:, 4], log[:, 5]
    late = t >= 0.5
    assert max(sf[late].max(), sr[late].max()) <= 0.3              # issue target
    mu_m_g = 0.3 * cal.vehicle.mass_kg * cal.vehicle.gravity_m_s2
    assert F.mean() >= 0.85 * mu_m_g                                # issue target
    assert np.abs(vx_est - V).max() < 0.5                           # the COO Vx keeps up
    assert log[:, 6].any()


def test_low_mu_launch_without_slip_limiting_spins(cal):
    log = launch(cal, t_end_s=1.5, slip_control=False)
    late = log[:, 0] >= 0.5
    assert log[late, 3].max() > 2.0 and log[late, 4].max() > 2.0   # dissertation: 2.5 / 5


def launch_full_chain(cal, mu, pedal, t_end_s, dt=5e-5):
    """VCU + both McuControllers + a compliant-shaft axle plant (2.11)-(2.16), TV idle.

    Measurements reach the ECUs at their CAN rates: wheel speeds, motor speed
    and torque every 10 ms (held in between), so the MCUs' freshness gating is
    exercised. Returns rows (t, V, F_total, slip_F, slip_R, fx_est, fx_target, tau_F, tau_R).
    """
    from ecu.mcu.control import McuController
    from ecu.mcu.state import McuInputs
    vcu = VcuController(cal, VcuOptions(), lateral=None)
    mcu = {a: McuController(cal, a) for a in "FR"}
    v, d = cal.vehicle, cal.drivetrain
    m, g, L, h = v.mass_kg, v.gravity_m_s2, v.wheelbase_m, v.cg_height_m
    a_, b_, r = v.cg_to_front_axle_m, v.cg_to_rear_axle_m, v.wheel_radius_m
    n, K, b = d.sun_to_carrier, d.half_shaft_stiffness_nm_rad, d.half_shaft_damping_nm_s_rad
    Jt, Jw, lag = d.trac_motor_inertia_kg_m2, d.wheel_inertia_kg_m2, cal.motor_limits.trac_time_constant_s
    S = {x: {"wt": 0.0, "th": [0.0, 0.0], "w": [0.0, 0.0], "tau": 0.0} for x in "FR"}
    cmd = {x: 0.0 for x in "FR"}
    meas = {x: (0.0, 0.0, 0.0, 0.0) for x in "FR"}
    V = ax = 0.0
    n_vcu, n_mcu = int(round(cal.tasks.vcu_period_s / dt)), int(round(cal.tasks.mcu_period_s / dt))
    avail = {x: 250.0 for x in "FR"}
    rows = []
    for k in range(int(t_end_s / dt)):
        t = k * dt
        if k % n_vcu == 0:
            meas = {x: (S[x]["w"][0], S[x]["w"][1], S[x]["wt"], S[x]["tau"]) for x in "FR"}
            inp = VcuInputs(t_s=t, pedal_pct=pedal(t), pedal_valid=True, ax_m_s2=ax, imu_valid=True, sas_valid=True)
            for x in "FR":
                inp.axle[x] = AxleFeedback(trac_torque_act_nm=meas[x][3], inv_valid=True, inv_state=1, mcu_valid=True,
                                           mcu_mode=1, avail_trac_torque_nm=avail[x], wheel_speed_l_rad_s=meas[x][0],
                                           wheel_speed_r_rad_s=meas[x][1], esc_valid=True, trac_speed_rad_s=meas[x][2])
            vout = vcu.step(inp)
        if k % n_mcu == 0:
            for x in "FR":
                rq = vout.axle[x]
                mo = mcu[x].step(McuInputs(
                    t_s=t, req_valid=True, req_mode=rq.req_mode, trac_force_target_n=rq.trac_force_target_n,
                    trac_torque_limit_nm=rq.trac_torque_limit_nm, tv_enable=False, wheel_speed_l_rad_s=meas[x][0],
                    wheel_speed_r_rad_s=meas[x][1], esc_valid=True, trac_torque_act_nm=meas[x][3],
                    trac_speed_rad_s=meas[x][2], inv_state=1, inv_valid=True, vx_est_m_s=vout.vx_est_m_s,
                    vx_valid=True))
                cmd[x], avail[x] = mo.trac_torque_cmd_nm, mo.avail_trac_torque_nm
        fz = {"F": m * g * b_ / L - m * ax * h / L, "R": m * g * a_ / L + m * ax * h / L}
        f_tot, slip = 0.0, {}
        for x in "FR":
            s = S[x]
            s["tau"] += dt / lag * (cmd[x] - s["tau"])
            th_dot = [n * s["wt"] - s["w"][i] for i in (0, 1)]                    # (2.13)-(2.14)
            t_hs = [K * s["th"][i] + b * th_dot[i] for i in (0, 1)]                # (2.7)-(2.8)
            s["wt"] += dt * (s["tau"] - n * (t_hs[0] + t_hs[1])) / Jt             # (2.11)
            for i in (0, 1):
                s["th"][i] += dt * th_dot[i]
                f = _mf((r * s["w"][i] - V) / max(abs(V), 0.5), mu, fz[x] / 2)
                s["w"][i] += dt * (t_hs[i] - r * f) / Jw                           # (2.15)-(2.16)
                f_tot += f
            slip[x] = max((r * s["w"][i] - V) / max(abs(V), 1.0) for i in (0, 1))
        ax = f_tot / m
        V += dt * ax
        if k % n_vcu == 0:
            rows.append((t, V, f_tot, slip["F"], slip["R"], vout.fx_est_n, vout.fx_target_n, cmd["F"], cmd["R"]))
    return np.array(rows)


@pytest.mark.slow
def test_low_mu_launch_full_chain_with_mcus(cal):
    # this module's tyre peaks at slip 0.18 (the bench plant's at 0.04 on mu 0.3): the target
    # slip is a calibration of the tyre, here the dissertation's 0.2, fixed (the friction-based
    # target assumes the ECU's slip stiffness [vehicle] tyre_long_stiffness_n, 3x this tyre's)
    cal = replace(cal, slip=replace(cal.slip, target=0.2, target_peak_share=0.0, feedforward_error=0.25))
    log = launch_full_chain(cal, 0.3, lambda t: 66.0, 2.0)
    t = log[:, 0]
    late = t >= 0.5
    assert max(log[late, 3].max(), log[late, 4].max()) <= 0.3
    assert log[:, 2].mean() >= 0.85 * 0.3 * cal.vehicle.mass_kg * cal.vehicle.gravity_m_s2
    assert log[-1, 5] == pytest.approx(log[-1, 2], rel=0.03)          # COO Fx against the truth


@pytest.mark.slow
def test_high_mu_pedal_steps_full_chain_tracks(cal):
    log = launch_full_chain(cal, 1.0, lambda t: 20.0 if t < 1.0 else 50.0, 2.0, dt=1e-4)
    t = log[:, 0]
    for t_check in (0.9, 1.9):
        i = int(np.argmin(np.abs(t - t_check)))
        assert log[i, 2] == pytest.approx(log[i, 6], rel=0.03)        # traction force tracks the target
    tail = log[t > 1.5, 7]
    assert tail.max() - tail.min() < 1.0                               # no torque chatter
