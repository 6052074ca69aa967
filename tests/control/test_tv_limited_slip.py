"""Per-wheel slip control through the TV motor (ecu/control/tv_limited_slip.py, issue 15)."""
import pytest

from ecu.control.calibration import load_calibration
from ecu.control.tv_limited_slip import TvLimitedSlip


@pytest.fixture
def lsd():
    return TvLimitedSlip(load_calibration())


def test_split_friction_shifts_force_to_the_gripping_wheel(lsd):
    """Left wheel spinning on ice, right gripping: F_TV = F_xL - F_xR goes negative and grows,
    and the axle limiter then regulates the gripping wheel's slip."""
    shifts = [lsd.step(0.3, 0.01, 0.03, 10.0, 0.0, True) for _ in range(20)]
    assert shifts[-1] < -lsd.c.engage_n
    assert all(b <= a + 1e-9 for a, b in zip(shifts, shifts[1:]))         # it keeps growing
    assert abs(shifts[-1]) <= lsd.f_tv_max_n
    assert lsd.axle_slip(0.3, 0.01) < 0.3                                  # no longer the spinning wheel
    mirrored = TvLimitedSlip(load_calibration())
    assert [mirrored.step(0.01, 0.3, 0.03, 10.0, 0.0, True) for _ in range(20)] == pytest.approx(
        [-x for x in shifts])


def test_uniform_friction_and_a_turn_shift_nothing(lsd):
    """Equal slips: no shift, the axle limiter sees the larger slip (an open differential).
    In a left turn the inner (left) wheel reads T r / Vx less slip: no shift either."""
    for _ in range(50):
        assert lsd.step(0.2, 0.2, 0.03, 10.0, 0.0, True) == 0.0
    assert lsd.axle_slip(0.2, 0.19) == 0.2
    r, vx = 0.3, 10.0
    kin = lsd.track_m * r / vx                                             # 0.0465 > the target width
    for _ in range(50):
        assert lsd.step(0.1 - kin, 0.1, 0.03, vx, r, True) == 0.0


def test_the_shift_ramps_out_when_not_active(lsd):
    for _ in range(30):
        lsd.step(0.3, 0.0, 0.03, 10.0, 0.0, True)
    s0 = lsd.shift_n
    assert s0 < 0.0
    step_max = lsd.f_tv_max_n * lsd.ts_s / lsd.c.release_time_s
    prev, n = s0, 0
    while lsd.shift_n != 0.0:
        lsd.step(0.3, 0.0, 0.03, 10.0, 0.0, False)
        assert abs(lsd.shift_n - prev) <= step_max + 1e-9                  # never a step
        prev, n = lsd.shift_n, n + 1
        assert n < 100
    assert lsd.axle_slip(0.3, 0.0) == 0.3


def test_walking_pace_shift_is_bounded_by_the_axle_force(lsd):
    """Below ``low_speed_m_s`` the shift never exceeds ``axle_force_share`` x the axle force (the
    slipping wheel keeps a driving shaft force, (4.19)-(4.20) with (5.33)); at speed the TV capacity
    bounds it as before."""
    c = lsd.c
    vx = 0.5 * c.low_speed_m_s
    for f_axle in (0.0, 400.0, 800.0, 1200.0, 600.0):   # the bound follows the axle force down too
        for _ in range(30):
            shift = lsd.step(0.01, 0.4, 0.03, vx, 0.0, True, axle_force_n=f_axle)
            assert 0.0 <= shift <= c.axle_force_share * f_axle + 1e-9
        assert shift == pytest.approx(c.axle_force_share * f_axle)   # it grows to the bound
    fast = TvLimitedSlip(load_calibration())
    for _ in range(100):
        shift = fast.step(0.01, 0.4, 0.03, 2.0 * c.low_speed_m_s, 0.0, True, axle_force_n=800.0)
    assert shift == pytest.approx(fast.f_tv_max_n)


def test_walking_pace_shift_never_reverses_and_holds(lsd):
    """Below ``low_speed_m_s`` a slip difference against the shift while the wheel it brakes is driven
    backwards (the shift's own braking) holds the shift's integral part: no growth the other way, and
    the P action, which flipped it, drops out; inside the dead band it holds too. At speed the same
    inputs reverse the shift (another road) and return it to 0."""
    vx = 0.5 * lsd.c.low_speed_m_s
    for _ in range(8):
        lsd.step(0.01, 0.4, 0.03, vx, 0.0, True, axle_force_n=3000.0)
    held = lsd.integral_n
    assert held > lsd.c.engage_n and lsd.shift_n > held                   # integral + P
    # the slipping (right) wheel braked backwards, the other one spinning up while it is, then alike
    # (each phase entered as a step: the first tasks of a phase see the predicted difference
    # d + T_p dd/dt swing through; then the shift sits still)
    for phase in ([(0.01, -0.5)] * 20, [(0.4, -0.1)] * 20, [(0.02, 0.02)] * 20):
        shifts = []
        for s_l, s_r in phase:
            shifts.append(lsd.step(s_l, s_r, 0.03, vx, 0.0, True, axle_force_n=3000.0))
            assert lsd.integral_n >= held - 1e-9 and shifts[-1] >= held - 1e-9    # never back, never reversed
            held = lsd.integral_n
        assert shifts[-10:] == pytest.approx([lsd.integral_n] * 10)       # holding, without P action
    fast = TvLimitedSlip(load_calibration())
    for _ in range(20):
        fast.step(0.01, 0.4, 0.03, 10.0, 0.0, True)
    assert fast.shift_n > 0.0
    for _ in range(40):
        fast.step(0.4, 0.01, 0.03, 10.0, 0.0, True)
    assert fast.shift_n < 0.0                                             # at speed it follows the road


def test_walking_pace_shift_started_the_wrong_way_turns(lsd):
    """Below ``low_speed_m_s`` a shift that favours the wheel spinning while the wheel it takes force
    from rolls (slip over -``braked_slip_share`` s*) started the wrong way (a launch transient): it
    turns towards the gripping wheel, within the walking-pace bound, instead of holding there (a
    split-mu-ice-left launch under task jitter held +270 N on the front to 3 m/s, 2976 N)."""
    c = lsd.c
    vx, f_axle = 0.5 * c.low_speed_m_s, 800.0
    for _ in range(8):                                  # the right wheel spins first: shift > 0
        lsd.step(0.01, 0.4, 0.03, vx, 0.0, True, axle_force_n=f_axle)
    assert lsd.shift_n > c.engage_n
    shifts = [lsd.step(0.4, 0.005, 0.03, vx, 0.0, True, axle_force_n=f_axle) for _ in range(40)]
    assert shifts[-1] < -c.engage_n                     # now towards the (gripping) right wheel
    assert all(abs(x) <= c.axle_force_share * f_axle + 1e-9 for x in shifts)
    # the same difference with the right wheel driven backwards by the shift: held
    held = TvLimitedSlip(load_calibration())
    for _ in range(8):
        held.step(0.01, 0.4, 0.03, vx, 0.0, True, axle_force_n=f_axle)
    base = held.integral_n
    for _ in range(40):
        held.step(0.4, -c.braked_slip_share * 0.03 - 0.01, 0.03, vx, 0.0, True, axle_force_n=f_axle)
    assert held.integral_n >= base - 1e-9 and held.shift_n > 0.0


def _feedforward_calibration(share: float = 1.0):
    """The shipped calibration with ``[tv_lsd] request_feedforward`` = ``share`` (shipped: 0.0, off;
    docs/traction-log.md (14))."""
    from msgspec.structs import replace

    cal = load_calibration()
    return replace(cal, tv_lsd=replace(cal.tv_lsd, request_feedforward=share))


def test_at_speed_a_change_of_the_axle_request_goes_to_the_gripping_wheel():
    """At speed, with the shift engaged (F_xL > F_xR towards the gripping left wheel), a rise of the
    axle request adds ``request_feedforward`` x the rise to the shift in the same task: with the low
    wheel at its limit the balance is |F_TV| = F_axle - 2 F_low ((4.19)-(4.20), (5.33)). A cut (the
    axle limiter's answer to slip) leaves it to the regulator. At walking pace, or without an
    engaged shift, the request does not move it. (The mechanism, at share 1.0; it ships off.)"""
    cal = _feedforward_calibration(1.0)
    lsd = TvLimitedSlip(cal)
    c = lsd.c
    assert c.request_feedforward > 0.0
    vx, s_l, s_r = 10.0, 0.01, 0.3                       # the right wheel slips: shift > 0
    for _ in range(10):
        lsd.step(s_l, s_r, 0.03, vx, 0.0, True, axle_request_n=2000.0)
    assert lsd.shift_n > c.engage_n
    twin = TvLimitedSlip(cal)                           # the same without the request's change
    for _ in range(10):
        twin.step(s_l, s_r, 0.03, vx, 0.0, True, axle_request_n=2000.0)
    up = lsd.step(s_l, s_r, 0.03, vx, 0.0, True, axle_request_n=2800.0)
    base = twin.step(s_l, s_r, 0.03, vx, 0.0, True, axle_request_n=2000.0)
    assert up - base == pytest.approx(c.request_feedforward * 800.0)
    down = lsd.step(s_l, s_r, 0.03, vx, 0.0, True, axle_request_n=2000.0)
    base = twin.step(s_l, s_r, 0.03, vx, 0.0, True, axle_request_n=2000.0)
    assert down - base == pytest.approx(c.request_feedforward * 800.0)   # the cut leaves it
    slow = TvLimitedSlip(cal)
    slow_twin = TvLimitedSlip(cal)
    v_walk = 0.5 * c.low_speed_m_s
    for x in (slow, slow_twin):
        for _ in range(10):
            x.step(s_l, s_r, 0.03, v_walk, 0.0, True, axle_force_n=3000.0, axle_request_n=2000.0)
    assert (slow.step(s_l, s_r, 0.03, v_walk, 0.0, True, axle_force_n=3000.0, axle_request_n=2800.0)
            == slow_twin.step(s_l, s_r, 0.03, v_walk, 0.0, True, axle_force_n=3000.0, axle_request_n=2000.0))
    idle = TvLimitedSlip(cal)
    idle.step(0.02, 0.02, 0.03, vx, 0.0, True, axle_request_n=2000.0)
    assert idle.step(0.02, 0.02, 0.03, vx, 0.0, True, axle_request_n=3000.0) == 0.0   # no shift: none


def _noisy_walking_slips(lsd, seed: int, n: int = 300):
    """Equal wheels at walking pace (V_x 0.5 m/s, uniform friction) read through the ESC's noise model
    ([wheel_speed_sensor]: white noise, then the DBC resolution), as slips (4.2) over the 1 m/s floor."""
    import numpy as np

    cal = load_calibration()
    sensor, r_w = cal.wheel_speed_sensor, cal.vehicle.wheel_radius_m
    rng = np.random.default_rng(seed)
    w_true = 0.5 * 1.03 / r_w                                   # both wheels at slip 0.03
    w = w_true + sensor.noise_std_rad_s * rng.standard_normal((n, 2))
    w = np.round(w / sensor.resolution_rad_s) * sensor.resolution_rad_s
    return (r_w * w - 0.5) / max(0.5, cal.slip.floor_speed_m_s)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_walking_pace_noise_starts_no_shift(seed):
    """Uniform friction at walking pace with the sensors' noise: the shift stays under ``engage_n`` (the
    axle limiter keeps regulating the larger slip). With the width at the slip target alone (0.03 m/s
    at walking pace, under the 0.021 m/s noise of the predicted difference) the walking-pace hold
    ratchets noise spikes up into a shift that favours one wheel (launch-low-mu with noise); either
    noise width stops it here."""
    from hil_sim.core.config import replace

    cal = load_calibration()
    slips = _noisy_walking_slips(TvLimitedSlip(cal), seed)
    shifted = TvLimitedSlip(cal)
    assert shifted.noise_width_m_s == pytest.approx(0.064, abs=0.002)
    bare = TvLimitedSlip(replace(cal, tv_lsd=replace(cal.tv_lsd, noise_sigmas=0.0)))
    for s_l, s_r in slips:
        shifted.step(s_l, s_r, 0.03, 0.5, 0.0, True, axle_force_n=1800.0)
        bare.step(s_l, s_r, 0.03, 0.5, 0.0, True, axle_force_n=1800.0)
        assert abs(shifted.shift_n) < shifted.c.engage_n
    assert abs(bare.integral_n) > shifted.c.engage_n            # the ratchet without the noise width


def test_the_axle_limiter_takes_a_favoured_wheel_that_spins(lsd):
    """A shift favouring the wheel that spins past the other (the other rolling): the axle limiter
    regulates the larger slip, not the gripping wheel's; with the other wheel braked by the shift
    (slip under -braked_slip_share x the width) the gripping wheel's regulation stays."""
    for _ in range(30):
        lsd.step(0.3, 0.0, 0.03, 10.0, 0.0, True)
    assert lsd.shift_n < -lsd.c.engage_n                        # favours the right wheel
    assert lsd.axle_slip(0.3, 0.02) == pytest.approx(0.02)      # the left spins: the shift holds it
    assert lsd.axle_slip(0.02, 0.3) == 0.3                      # the favoured right wheel spins
    assert lsd.axle_slip(-0.2, 0.3) == pytest.approx(-0.2)      # ... with the left braked: the shift's own
