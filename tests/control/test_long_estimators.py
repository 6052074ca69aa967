"""COO of the axle tyre forces (4.25)-(4.28), COO of Vx (4.29)-(4.30), slip (4.2)/(4.3)."""
import msgspec
import numpy as np
import pytest

from ecu.control.axle_model import traction_model
from ecu.control.calibration import load_calibration
from ecu.control.longitudinal import CooFx, CooVx, slip_ratio


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


def _simulate_axle(cal, tau_nm, forces_n, t_end_s, coo, h=0.0002):
    """The linear axle model (4.15)-(4.20), integrated finely, with known tyre forces."""
    m = traction_model(cal, "exogenous")
    n = cal.drivetrain.sun_to_carrier
    x = np.array([5.0, 15.0 / n, 0.0, 0.0, 15.0, 15.0])
    ts = cal.tasks.vcu_period_s
    est = []
    for k in range(int(t_end_s / ts)):
        t = k * ts
        tau = tau_nm(t)
        est.append(coo.step(tau, x[4], x[5], x[0]))
        for _ in range(int(round(ts / h))):
            F = np.asarray(forces_n(t))
            x = x + h * (m.A @ x + m.B[:, 0] * tau + m.E @ F)       # RK-free: h small
    return np.array(est), x


def test_coo_fx_converges_to_known_constant_force(cal):
    coo = CooFx(cal)
    est, _ = _simulate_axle(cal, lambda t: 120.0, lambda t: (1800.0, 1400.0), 1.0, coo)
    fl, fr = est[-1]
    assert fl == pytest.approx(1800.0, rel=0.02)
    assert fr == pytest.approx(1400.0, rel=0.02)
    # and within 0.2 s of a change
    i = int(0.2 / cal.tasks.vcu_period_s)
    assert est[i:, 0] == pytest.approx(np.full(len(est) - i, 1800.0), rel=0.02)


def test_coo_fx_follows_force_step_with_torque_steps(cal):
    coo = CooFx(cal)
    tau = lambda t: 60.0 if t < 0.5 else 150.0
    forces = lambda t: (900.0, 900.0) if t < 0.5 else (2600.0, 2600.0)
    est, _ = _simulate_axle(cal, tau, forces, 1.2, coo)
    assert est[-1].sum() == pytest.approx(5200.0, rel=0.02)
    assert est[45].sum() == pytest.approx(1800.0, rel=0.02)


def test_coo_vx_follows_integrated_ax(cal):
    coo = CooVx(cal)
    coo.reset(0.0)                          # known start (else it starts from the slowest wheel)
    ts = cal.tasks.vcu_period_s
    r = cal.vehicle.wheel_radius_m
    v_true, vs, trues = 0.0, [], []
    for k in range(500):
        t = k * ts
        ax = 2.5 if t < 3.0 else -1.0 + 0.5 * np.sin(3 * t)
        v_true += ax * ts
        # wheels spinning (slip 30 %), so the wheel correction must stay out
        w = v_true * 1.3 / r + 1.0
        vs.append(coo.step(ax, [w, w, w, w], pedal_pct=50.0))
        trues.append(v_true)
    np.testing.assert_allclose(vs, trues, atol=0.05)
    assert coo.fx_hat_n == pytest.approx(cal.vehicle.mass_kg * ax)      # (4.30): F_hat = m Ax


def test_coo_vx_holds_zero_at_standstill_and_bounded_by_slowest_wheel(cal):
    coo = CooVx(cal)
    for _ in range(100):
        assert coo.step(0.3, [0.0, 0.0, 0.0, 0.0], pedal_pct=0.0) == 0.0   # accelerometer bias ignored
    coo.reset(10.0)
    r = cal.vehicle.wheel_radius_m
    for _ in range(600):                    # estimate drifts above the free-rolling wheels: pulled back
        v = coo.step(0.0, [8.0 / r] * 4, pedal_pct=10.0)
    assert v == pytest.approx(8.0, abs=0.1)
    coo.reset()                             # started while moving: from the slowest wheel
    assert coo.step(0.0, [30.0, 31.0, 30.5, 30.2], pedal_pct=20.0) == pytest.approx(30.0 * r)
    assert coo.step(1.0, [], ax_valid=True) == pytest.approx(30.0 * r + 0.01)   # no wheels: (4.30) only


def test_slip_definitions_and_floor():
    r, floor = 0.33, 1.0
    # (4.2) accelerating: (R w - Vx)/(R w)
    assert slip_ratio(40.0, 10.0, r, floor, "dissertation") == pytest.approx((13.2 - 10) / 13.2)
    # (4.3) decelerating: (Vx - R w)/Vx, negative when braking
    assert slip_ratio(20.0, 10.0, r, floor, "dissertation") == pytest.approx(-(10 - 6.6) / 10)
    # floor: at standstill a creeping wheel gives a finite slip, never a division by zero
    assert slip_ratio(0.5, 0.0, r, floor, "dissertation") == pytest.approx(0.165)
    assert slip_ratio(0.0, 0.0, r, floor, "dissertation") == 0.0
    assert slip_ratio(0.5, 0.0, r, floor, "sae") == pytest.approx(0.165)
    assert slip_ratio(40.0, 10.0, r, floor, "sae") == pytest.approx(0.32)
    assert slip_ratio(20.0, 10.0, r, floor, "sae") == pytest.approx(-0.34)
    # (4.2) is bounded by 1 when driving, the Vx-denominator form is not
    assert slip_ratio(300.0, 2.0, r, floor, "dissertation") < 1.0
    assert slip_ratio(300.0, 2.0, r, floor, "sae") > 40.0


def _run_with_stall(cal, coo, gap_s, wheels_of, t_end_s, a_m_s2=2.0, v0_m_s=8.0, t_stall_s=1.0):
    """The VCU's calls to CooVx on the wall clock: one step every task period, but no step for
    ``gap_s`` at ``t_stall_s`` (a machine stall), dt capped at ``[vcu] max_step_gap_s`` like
    VcuControl._elapsed_s. The car accelerates at a_m_s2, the IMU reads it; ``wheels_of(t, v)``
    gives the wheel speeds. Returns (t, estimate, true speed) after each step."""
    ts = cal.tasks.vcu_period_s
    coo.reset(v0_m_s)
    t, t_prev, out = 0.0, 0.0, []
    while t < t_end_s:
        v = v0_m_s + a_m_s2 * (t + ts)          # the first step integrates one period from v0
        gap = t - t_prev if out else ts
        est = coo.step(a_m_s2, wheels_of(t, v), pedal_pct=60.0,
                       dt_s=min(gap, cal.vcu.max_step_gap_s), gap_s=gap)
        out.append((t, est, v))
        t_prev = t
        t = t + gap_s if t < t_stall_s <= t + ts else t + ts
    return np.array(out)


@pytest.mark.parametrize("gap_s", [0.1, 0.25, 0.4])
def test_coo_vx_returns_after_a_stall(cal, gap_s):
    """After a 0.1-0.4 s stall (the capped integration loses up to 0.56 m/s at 2 m/s2) with the
    wheels rolling at the car's speed (+0.5 % slip) and one of them braked by the TV motor to
    60 % of it for 0.3 s after the stall (the wall run that stayed 0.7 m/s low), the estimate is
    within 1 % of the car's speed 0.5 s after the braked wheel rolls again (0.8 s after the
    stall; there the gentle pull towards the wheels, ``wheel_correction_max_slip``, goes on)
    and stays there."""
    r = cal.vehicle.wheel_radius_m

    def wheels(t, v):
        w = 1.005 * v / r
        return [w, w, w, 0.6 * w if 1.0 < t < 1.0 + gap_s + 0.3 else w]

    res = _run_with_stall(cal, CooVx(cal), gap_s, wheels, 3.0)
    t, est, v = res.T
    assert est[t < 1.0] == pytest.approx(v[t < 1.0], abs=0.02)            # before: (4.30) tracks it
    late = t >= 1.0 + gap_s + 0.3 + 0.5
    assert (np.abs(est - v) / v)[late].max() < 0.01      # inside the wheel correction's 1 % again
    # without the recovery (stall_gap_s = 0: off) it stays low: the test can fail
    cal_off = msgspec.structs.replace(cal, coo_vx=msgspec.structs.replace(cal.coo_vx, stall_gap_s=0.0))
    t2, est2, v2 = _run_with_stall(cal_off, CooVx(cal_off), gap_s, wheels, 3.0).T
    assert (v2 - est2)[-1] > 0.1


def test_coo_vx_after_a_stall_does_not_follow_wheels_spinning_on_ice(cal):
    """On ice (Ax 1.2 m/s2) all four wheels spin 3 m/s over the car's speed through a 0.4 s stall
    and after it: the estimate rises by at most the recovery's bound, gap x (|Ax| + margin), over
    the car's speed, and never towards the wheels beyond it."""
    r = cal.vehicle.wheel_radius_m
    gap_s, a = 0.4, 1.2
    res = _run_with_stall(cal, CooVx(cal), gap_s, lambda t, v: [(v + 3.0) / r] * 4, 3.0, a_m_s2=a)
    t, est, v = res.T
    over = gap_s * cal.coo_vx.stall_accel_margin_m_s2        # gap x (|Ax| + margin) less the integrated
    assert (est - v).max() <= over + 0.01
    assert est[-1] == pytest.approx(v[-1], abs=over + 0.01)   # the wheels stay 3 m/s over


def test_coo_vx_pull_down_leaves_out_a_wheel_the_tv_shift_brakes(cal):
    """Under drive a wheel is slower than the car only while something brakes it: the TV limited
    slip's shift takes drive force from the ice wheel and brakes it below the car's speed. Pulled
    towards all four wheels the estimate follows that wheel down (the drift pull-down, 0.5/s);
    with the braked wheel left out of the reference wheels it stays on the car (a split-mu-ice-left
    wall run fell 0.55 m/s low without a stall and both limiters held their floor to the end)."""
    r, ts = cal.vehicle.wheel_radius_m, cal.tasks.vcu_period_s
    errors = {}
    for leave_out in (False, True):
        coo = CooVx(cal)
        coo.reset(15.0)
        v = 15.0
        for _ in range(100):                             # 1 s at 1 m/s2
            v += 1.0 * ts
            driven = v * 1.04 / r                          # gripping wheels at 4 % slip
            braked = v * 0.8 / r                           # the ice wheel the shift brakes
            wheels = [braked, driven, driven * 1.2, driven]  # FL braked (F_TV < 0), RL spinning
            ref = [driven, driven * 1.2, driven] if leave_out else None
            est = coo.step(1.0, wheels, pedal_pct=50.0, reference_wheels_rad_s=ref)
        errors[leave_out] = est - v
    assert errors[False] < -0.5                          # followed the braked wheel down
    assert abs(errors[True]) < 0.02


def test_vcu_reference_wheels_leave_out_the_wheel_the_shift_brakes(cal):
    """The VCU gives the V_x estimate every valid wheel but the one an axle's TV shift (at least
    ``[tv_lsd] engage_n``) takes force from: F_TV = F_xL - F_xR < 0 brakes the left wheel."""
    from ecu.vcu.control import VcuController
    from ecu.vcu.state import AxleFeedback
    vcu = VcuController(cal, lateral=None)
    fb = {a: AxleFeedback(wheel_speed_l_rad_s=10.0 + i, wheel_speed_r_rad_s=20.0 + i, esc_valid=True)
          for i, a in enumerate("FR")}
    assert vcu._reference_wheels(fb) == [10.0, 20.0, 11.0, 21.0]
    vcu.lsd["F"].shift_n = -2.0 * cal.tv_lsd.engage_n       # the front's left wheel braked
    vcu.lsd["R"].shift_n = 0.5 * cal.tv_lsd.engage_n        # too small to brake a wheel
    assert vcu._reference_wheels(fb) == [20.0, 11.0, 21.0]
    vcu.lsd["R"].shift_n = 3.0 * cal.tv_lsd.engage_n        # the rear's right wheel braked
    fb["F"].esc_valid = False
    assert vcu._reference_wheels(fb) == [11.0]


def test_vcu_reset_forgets_the_wheel_speed_noise_it_saw(cal):
    """A reset VCU starts as a new one: the seen-noise estimators and the held noise per axle are
    cleared with the rest of its state (a held noise would raise the slip limiter's engagement)."""
    import random

    from ecu.vcu.control import VcuController
    vcu = VcuController(cal, lateral=None)
    rng = random.Random(3)
    for a in "FR":
        for _ in range(400):
            vcu.wheel_noise[a].update(rng.gauss(0.0, 0.05))
        assert vcu.wheel_noise[a].n > 0 and vcu.wheel_noise[a].held > 0.0
    vcu.reset()
    fresh = VcuController(cal, lateral=None)
    for a in "FR":
        assert vcu.wheel_noise[a].held == 0.0
        assert vars(vcu.wheel_noise[a]) == vars(fresh.wheel_noise[a])


def test_vcu_seen_noise_takes_fresh_esc_samples_only(cal):
    """On the wall clock a VCU task can run before the next ESC_WheelSpeeds_x frame and read the held
    sample again (AxleFeedback.esc_fresh False). A held sample of a moving wheel-speed difference
    (the slip of one wheel rising, noise-free: 0.05 rad/s per task, quantised to the DBC's 0.01)
    makes second differences -v, 2v, -v: the pattern of white noise, so a noise-free sensor read
    as noisy (share 1.0 with every 4th task a held one). Only fresh samples update the estimate
    (as in the TV motor): share 0, as without the held tasks."""
    from ecu.vcu.control import VcuController
    from ecu.vcu.state import AxleFeedback

    def share(fresh_flag: bool) -> float:
        vcu = VcuController(cal, lateral=None)
        d, out = 0.0, 0.0
        for k in range(300):
            held = k % 4 == 3
            if not held:
                d = round((10.0 + 0.05 * k) / 0.01) * 0.01
            fb = AxleFeedback(wheel_speed_l_rad_s=d, wheel_speed_r_rad_s=0.0, esc_valid=True,
                              esc_fresh=not (held and fresh_flag))
            out = vcu._seen_noise_share({"F": fb, "R": AxleFeedback(esc_valid=False)})
        return out

    assert share(fresh_flag=False) > 0.5          # every sample taken: the held ones read as noise
    assert share(fresh_flag=True) == 0.0


def test_vcu_seen_noise_starts_afresh_after_an_esc_dropout(cal):
    """The seen-noise estimator of an axle (SeenNoise on its wheel-speed difference, ecu.vcu.control)
    forgets the samples from before its ESC frame was lost, as the slip limiter it feeds does: after
    the dropout it is what a new estimator makes of the samples since (second differences across the
    gap are the wheels' motion during it, not the sensor's noise; a held share would raise the limiter's
    walking-pace engagement). Before, it went on from the samples before the gap. The other axle's
    estimator, whose ESC frame stayed, keeps all of its samples."""
    import random

    from ecu.control.sensor_noise import SeenNoise, difference_std
    from ecu.vcu.control import VcuController
    from ecu.vcu.state import AxleFeedback, VcuInputs

    vcu = VcuController(cal, lateral=None)
    rng = random.Random(5)
    since = []
    for k in range(300):
        lost = 150 <= k < 170                      # ESC_WheelSpeeds_F lost for 0.2 s
        inp = VcuInputs(t_s=0.01 * k, pedal_pct=30.0, pedal_valid=True, imu_valid=True, sas_valid=True)
        for a in "FR":
            w = 5.0 / 0.33 + 0.02 * k
            inp.axle[a] = AxleFeedback(inv_valid=True, inv_state=1, mcu_valid=True, mcu_mode=1,
                                       avail_trac_torque_nm=250.0, trac_speed_rad_s=8.0 * w,
                                       wheel_speed_l_rad_s=w + rng.gauss(0.0, 0.02),
                                       wheel_speed_r_rad_s=w + 0.3 + rng.gauss(0.0, 0.02),
                                       esc_valid=not (lost and a == "F"))
        if k >= 170:
            since.append(inp.axle["F"].wheel_speed_l_rad_s - inp.axle["F"].wheel_speed_r_rad_s)
        vcu.step(inp)
    fresh = SeenNoise.from_cal(cal.slip, cal.tasks.vcu_period_s, difference_std(cal.wheel_speed_sensor))
    for x in since:
        fresh.update(x)
    assert vars(vcu.wheel_noise["F"]) == vars(fresh)
    assert vcu.wheel_noise["R"].n == 300 - 4 and vcu.wheel_noise["R"].held > 0.0
