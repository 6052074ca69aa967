"""VCU + both MCUs against the bench plant in-process (no bus processes), sensors at their CAN rates.

`PlantSim` (plant/sim.py) with the scenario's driver; ECU inputs are built as
the input sides would (wheel speeds, motor feedback every 10 ms, TvSpeed every
100 ms, held in between); MCU commands go to the plant's inverters at the MCU
task period (calibration ``[tasks] mcu_period_s``, the DBC cycle of
MCU_x_InvCmd: 10 ms).

Two timings:

- ``bus=False`` (ideal): every ECU sees the sample of the same millisecond, the
  MCU the VCU request of the same task. This is what the loop looked like
  before the bench existed, and it hid the bench failure of launch-low-mu
  (peak slip 1.0 after 0.5 s, mean traction 2936 N on the bench, 0.28 and
  3605 N here).
- ``bus=True``: the delays and quantisation of the real bench (recording of
  ``hil-sim bench``: frames are delivered 0.2-3.5 ms after their task; a task
  reads what was delivered before its tick): the VCU task at t reads
  ESC/IMU/INV_Fb/pedal sampled at t - 10 ms and the MCU_Status of t - 20 ms
  (20 ms cycle); the MCU task at t reads the VCU_AxleReq of the last VCU task
  before t (t - 10 ms with both tasks at 10 ms in phase), ESC/INV_Fb sampled at
  or before t - 2 ms (1.1-2.2 ms delivery), VCU_Status (VxEst, 20 ms cycle) of
  t - 20 ms or so; MCU_x_InvCmd reaches the inverter in the same millisecond.
  Signals are quantised to their DBC resolution. This harness reproduces the
  bench's launch-low-mu figures to the newton, and it is the test that catches
  delay-sensitive slip control (`test_launch_low_mu_with_bus_timing`).
"""
import math

import numpy as np
import pytest

from ecu.control.calibration import load_calibration
from ecu.mcu.control import McuController
from ecu.mcu.state import McuInputs
from ecu.vcu.control import VcuController, VcuOptions
from ecu.vcu.state import AxleFeedback, VcuInputs

RPM = 2.0 * math.pi / 60.0

# DBC resolutions (dbc/eawd.dbc) of the signals the loop passes on
_Q = {"TracForceTarget": 0.5, "TracTorqueCmd": 0.01, "TvTorqueCmd": 0.01, "TracSpeed": 1.0,
      "TracTorqueAct": 0.01, "VxEst": 0.01, "AvailTracTorque": 1.0, "TracTorqueLimit": 1.0,
      "TvForceTarget": 0.5, "TvSpeed": 1.0}


def _q(name, x):
    res = _Q[name]
    return round(x / res) * res


def vcu_inputs(t_s: float, s: dict, mcu_out: dict, q=_q) -> VcuInputs:
    """The VCU's inputs as its frames deliver them: the plant's frame signals ``s`` (imu, ped, sas,
    and per axle (wheel speeds, inverter feedback)), the MCU outputs that carried MCU_Status per
    axle (None: none yet); ``q`` quantises a signal to its DBC resolution."""
    imu, ped = s["imu"], s["ped"]
    inp = VcuInputs(t_s=t_s, pedal_pct=ped["PedalPosition"], pedal_valid=True, ax_m_s2=imu["Ax"],
                    ay_m_s2=imu["Ay"], yaw_rate_rad_s=imu["YawRate"], imu_valid=True, sas_valid=True,
                    steering_wheel_angle_rad=math.radians(s["sas"]["SteeringWheelAngle"]),
                    steering_wheel_rate_rad_s=math.radians(s["sas"]["SteeringWheelRate"]))
    for a in "FR":
        w, iv = s[a]
        mo = mcu_out[a]
        inp.axle[a] = AxleFeedback(
            trac_torque_act_nm=q("TracTorqueAct", iv["TracTorqueAct"]),
            tv_torque_act_nm=q("TracTorqueAct", iv["TvTorqueAct"]),
            trac_speed_rad_s=q("TracSpeed", iv["TracSpeed"]) * RPM,
            inv_state=iv["InvState"], inv_valid=True, mcu_mode=mo.mcu_mode if mo else 0,
            mcu_valid=mo is not None,
            avail_trac_torque_nm=q("AvailTracTorque", mo.avail_trac_torque_nm) if mo else 0.0,
            wheel_speed_l_rad_s=w["WheelSpeedL"], wheel_speed_r_rad_s=w["WheelSpeedR"], esc_valid=True)
    return inp


def mcu_inputs(t_s: float, rq, w: dict, iv: dict, tv_speed_rpm: float, vx_out, q=_q) -> McuInputs:
    """An MCU's inputs as its frames deliver them: the VCU's axle request ``rq`` (None: none yet),
    the ESC wheel speeds ``w``, the inverter feedback ``iv`` and TV motor speed, the VCU output
    that carried VxEst (None: none yet); ``q`` quantises a signal to its DBC resolution."""
    return McuInputs(
        t_s=t_s, req_valid=rq is not None, req_mode=rq.req_mode if rq else 0,
        trac_force_target_n=q("TracForceTarget", rq.trac_force_target_n) if rq else 0.0,
        tv_force_target_n=q("TvForceTarget", rq.tv_force_target_n) if rq else 0.0,
        trac_torque_limit_nm=q("TracTorqueLimit", rq.trac_torque_limit_nm) if rq else 0.0,
        tv_enable=rq.tv_enable if rq else False,
        wheel_speed_l_rad_s=w["WheelSpeedL"], wheel_speed_r_rad_s=w["WheelSpeedR"],
        esc_valid=True, trac_torque_act_nm=q("TracTorqueAct", iv["TracTorqueAct"]),
        trac_speed_rad_s=q("TracSpeed", iv["TracSpeed"]) * RPM,
        tv_speed_rad_s=q("TvSpeed", tv_speed_rpm) * RPM, inv_state=iv["InvState"],
        inv_valid=True, vx_est_m_s=q("VxEst", vx_out.vx_est_m_s) if vx_out else 0.0,
        vx_valid=vx_out is not None)


def run_scenario(name: str, t_end_s: float, bus: bool = False, seed: int | None = None, options: dict | None = None,
                 noise: bool | None = None, mu: float | None = None, cal=None, vcu_phase_ms: int = 0,
                 lateral: bool = False):
    """Closed loop on the scenario; returns rows (t, pedal, fx_total, FxTarget, FxEst, slip_f, slip_r,
    vx, vx_est, force_req_f, force_req_r, trac_cmd_f, trac_cmd_r, lateral deviation, lowest wheel slip). ``noise``: sensor noise and a
    seeded sensor bias on (plant/sensors.py); ``mu``: another road friction; ``cal``: a calibration
    (default: the shipped one); ``vcu_phase_ms`` (bus timing only): the VCU task runs that long
    after the plant's 10 ms frames (>= 3: it reads the ESC/IMU/INV_Fb sampled in the same slot
    instead of the previous one; the bench runs it in phase, 0); ``lateral``: the VCU's lateral chain
    and TV path on (steering from the plant's driver), else F_TV = 0."""
    from hil_sim.core.config import replace

    from hil_sim.scenario import apply_overrides, load_scenario
    from plant.sim import PlantSim
    sc = apply_overrides(load_scenario(name), mu=mu)
    if noise is not None:
        sc = replace(sc, sensors=replace(sc.sensors, noise=noise, bias=noise))
    sim = PlantSim(sc, seed=seed)
    cal = load_calibration() if cal is None else cal
    e = sc.ecu
    opts = dict(controller=e.controller, yaw_ref_limit=e.yaw_ref_limit, slip_control=e.slip_control,
                fx_adjust=e.fx_adjust, tv_enable=e.tv_enable)
    opts.update(options or {})
    vcu = VcuController(cal, VcuOptions(**opts), lateral="auto" if lateral else None)
    mcu = {a: McuController(cal, a) for a in "FR"}
    q = _q if bus else (lambda _n, x: x)
    samples = {}                      # plant time [ms] -> sensor frames sampled then
    vcu_hist = {}                     # VCU task time [ms] -> VcuOutputs
    mcu_hist = {a: {} for a in "FR"}  # MCU task time [ms] -> McuOutputs
    vout, rows = None, []
    mcu_ms = round(cal.tasks.mcu_period_s * 1000)
    for k in range(int(t_end_s / 0.001)):
        t = k * 0.001
        if k % 10 == 0:
            fb2 = {a: sim.inverter2_signals(a) for a in "FR"} if k % 100 == 0 else samples[k - 10]["fb2"]
            samples[k] = {"imu": sim.imu_signals(), "ped": sim.pedal_signals(), "fb2": fb2, "sas": sim.sas_signals(),
                          **{a: (sim.wheel_speed_signals(a), sim.inverter_signals(a)) for a in "FR"}}
            s = samples[k - 10] if bus and k >= 10 and vcu_phase_ms < 3 else samples[k]
            if bus:
                k_st = ((k - 4) // 20) * 20 if k >= 20 else None           # MCU_Status, 20 ms cycle
                mo_hist = {a: mcu_hist[a].get(k_st) if k_st is not None else None for a in "FR"}
            else:
                k_mo = ((k - 1) // mcu_ms) * mcu_ms                            # the last MCU task before t
                mo_hist = {a: mcu_hist[a].get(k_mo) if k >= 1 else None for a in "FR"}
            vout = vcu.step(vcu_inputs(t, s, mo_hist, q))
            vcu_hist[k] = vout
            tr = sim.truth()
            rows.append([t, tr["pedal_pct"], tr["fx_total_n"], vout.fx_target_n, vout.fx_est_n,
                         max(abs(tr["slip_ratio_fl"]), abs(tr["slip_ratio_fr"])),
                         max(abs(tr["slip_ratio_rl"]), abs(tr["slip_ratio_rr"])), tr["vx_m_s"], vout.vx_est_m_s,
                         vout.axle["F"].trac_force_target_n, vout.axle["R"].trac_force_target_n,
                         tr["trac_torque_f_nm"], tr["trac_torque_r_nm"], tr["lateral_deviation_m"],
                         min(tr[f"slip_ratio_{w}"] for w in ("fl", "fr", "rl", "rr"))])
        if k % mcu_ms == 0:
            if bus:
                kv = ((k - 1) // 10) * 10                 # VCU_AxleReq of the last VCU task before t
                ks = ((k - 2) // 10) * 10                 # ESC / INV_Fb delivered 1.1-2.2 ms after sampling
                kst = ((k - 3) // 20) * 20                # VCU_Status (VxEst), 20 ms cycle
                v_req = vcu_hist.get(kv)
                v_st = vcu_hist.get(kst)
                s = samples[max(ks, 0)]
            else:
                v_req = v_st = vout
                s = samples[(k // 10) * 10]
            for a in "FR":
                w, iv = s[a]
                rq = v_req.axle[a] if v_req is not None else None
                mo = mcu[a].step(mcu_inputs(t, rq, w, iv, s["fb2"][a]["TvSpeed"], v_st, q))
                mcu_hist[a][k] = mo
                sim.inverters[a].receive(t, q("TracTorqueCmd", mo.trac_torque_cmd_nm),
                                         q("TvTorqueCmd", mo.tv_torque_cmd_nm), mo.inv_mode, True)
        sim.step(1)
    return np.array(rows)


def low_mu_figures(log, cal):
    """(peak slip front, rear after the first 0.5 s of the run, mean traction with the pedal pressed,
    as hil_sim/metrics.py computes them, max |Vx_est - Vx|)."""
    t, pedal = log[:, 0], log[:, 1]
    on = pedal > 0.0
    late = t >= 0.5
    return log[late, 5].max(), log[late, 6].max(), log[on, 2].mean(), np.abs(log[:, 8] - log[:, 7]).max()


@pytest.mark.slow
def test_launch_low_mu_on_the_bench_plant():
    cal = load_calibration()
    sf, sr, fmean, dv = low_mu_figures(run_scenario("launch-low-mu", 6.5), cal)
    mu_m_g = 0.3 * cal.vehicle.mass_kg * cal.vehicle.gravity_m_s2
    assert sf <= 0.3 and sr <= 0.3
    assert fmean >= 0.85 * mu_m_g
    assert dv < 0.5                                                          # COO Vx on ice


@pytest.mark.slow
@pytest.mark.parametrize("noise,seed,mu", [(False, 1, None), (True, 1, None), (True, 2, None), (True, 3, None),
                                           (False, 1, 0.2), (True, 2, 0.25)])
def test_launch_low_mu_with_bus_timing(noise, seed, mu):
    """The bench failure (slip 1.03/1.0 after 0.5 s, 2936 N: this loop with the old calibration
    gives exactly the bench's figures) must not come back: nominal, with sensor noise and bias at
    three seeds, and on mu 0.2 / 0.25 (measured 0.11-0.27 peak slip, 0.88-0.90 mu m g).
    Known gap: on mu >= 0.35 the first saturation comes at ~0.45-0.5 s and its overshoot
    (0.3-0.4) falls inside the metric window at some seeds."""
    cal = load_calibration()
    log = run_scenario("launch-low-mu", 6.5, bus=True, seed=seed, noise=noise, mu=mu)
    sf, sr, fmean, dv = low_mu_figures(log, cal)
    mu_m_g = (mu or 0.3) * cal.vehicle.mass_kg * cal.vehicle.gravity_m_s2
    assert sf <= 0.3 and sr <= 0.3
    assert fmean >= 0.85 * mu_m_g
    assert dv < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("mu,seed", [(0.35, 3), (0.4, 3), (0.4, 1)])
def test_vcu_task_phased_after_the_sensor_frames_closes_the_high_mu_gap(mu, seed):
    """The known gap of the bench (mu >= 0.35, first saturation at ~0.5 s: peak slip 0.3-0.4 at
    some seeds) closes when the VCU task runs 3 ms after the plant's 10 ms frames instead of in
    phase with them (it then reads this slot's wheel speeds, 10 ms less loop delay): a scheduling
    change of ecu/vcu/process.py (`rt.every(..., offset_s=0.003)`), proposed, not applied here."""
    cal = load_calibration()
    log = run_scenario("launch-low-mu", 6.5, bus=True, seed=seed, noise=True, mu=mu, vcu_phase_ms=3)
    sf, sr, fmean, dv = low_mu_figures(log, cal)
    assert sf <= 0.3 and sr <= 0.3
    assert fmean >= 0.85 * mu * cal.vehicle.mass_kg * cal.vehicle.gravity_m_s2


@pytest.mark.slow
def test_first_slip_limiter_passes_ideal_but_fails_with_bus_timing():
    """Why the ideal loop is not enough: the first slip limiter (fuzzy rate + P on the slip error,
    target 0.2, no feed-forward, no delay compensation, no launch limit) passes there and fails
    with the bench's delays."""
    from hil_sim.core.config import replace

    cal = load_calibration()
    old = replace(
        cal, slip=replace(cal.slip, table="slip_limit", relative_error=False, target_peak_share=0.0,
                          target=0.2, proportional_gain=4.0, prediction_time_s=0.0,
                          feedforward_margin=0.0, launch_lead_n=0.0),
        coo_vx=replace(cal.coo_vx, wheel_correction_max_slip=0.05),
        mcu_trac=replace(cal.mcu_trac, reference_time_constant_decrease_s=-1.0))
    ideal = low_mu_figures(run_scenario("launch-low-mu", 6.5, bus=False, cal=old), old)
    bus = low_mu_figures(run_scenario("launch-low-mu", 6.5, bus=True, cal=old), old)
    # (bench plant with the tread deflection saturated: 0.47 with the bench timing, it was 1.0)
    assert max(ideal[:2]) <= 0.3 and max(bus[:2]) > 0.4


@pytest.mark.slow
def test_launch_high_mu_tracking_on_the_bench_plant():
    log = run_scenario("launch-high-mu", 8.0)                                # steps 15 % and 30 %
    for t_check in (3.5, 7.5):
        i = int(np.argmin(np.abs(log[:, 0] - t_check)))
        assert log[i, 2] == pytest.approx(log[i, 3], rel=0.03)              # traction follows the pedal
        assert log[i, 4] == pytest.approx(log[i, 2], rel=0.02)              # COO Fx follows the truth
    assert max(log[:, 5].max(), log[:, 6].max()) < 0.15



@pytest.mark.slow
def test_launch_low_mu_no_wheel_driven_backwards():
    """Issue 15: no wheel under slip -0.1 during the ice launch (the first cut of the rate/feed-
    forward limiter drove them to -0.12; the walking-pace regulation holds the wheels' speed)."""
    log = run_scenario("launch-low-mu", 1.5, bus=True)
    assert log[log[:, 1] > 0.0, 14].min() >= -0.1


@pytest.mark.slow
def test_split_friction_launch_with_the_tv_limited_slip():
    """Issue 15: on ice left / asphalt right the TV limited slip gives >= 1.8x the traction of the
    same car with TV off, the car within 0.5 m of its lane (lateral chain on)."""
    on = run_scenario("split-mu-ice-left", 8.0, bus=True, lateral=True)
    off = run_scenario("split-mu-ice-left-tv-off", 8.0, bus=True, lateral=True)
    pressed_on, pressed_off = on[:, 1] > 0.0, off[:, 1] > 0.0
    assert on[pressed_on, 2].mean() >= 1.8 * off[pressed_off, 2].mean()
    assert np.abs(on[:, 13]).max() <= 0.5
