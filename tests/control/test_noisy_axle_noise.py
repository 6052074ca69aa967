"""The noisy ice launch (launch-low-mu, ``noise = true``): the wheel-speed noise the VCU sees is the
ESC's, one sensor model on all four wheels (ecu.vcu.control._seen_noise_share), and, with it seen, the
engaged slip limiter regulates the slip of the axle's two wheels without the bias of the higher of two
noisy readings (ecu.vcu.control._axle_slip, ``[slip] axle_slip_noise_sigmas``)."""
from __future__ import annotations

import math
import random

import pytest

from ecu.control.calibration import load_calibration
from hil_sim.campaign.runs import run_bench


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


def _launch_limits():
    from hil_sim.scenario import load_scenario

    return {c.metric: c.value for c in load_scenario("launch-low-mu").pass_criteria}


def test_vcu_takes_the_esc_noise_seen_on_either_axle_for_both(cal):
    """The rear wheels' difference oscillates at 12.5-37.5 Hz (the walking-pace cycle, the wheel/shaft
    mode), which makes the lag-two product of SeenNoise negative: that axle's estimate reads no noise
    though its sensors have the model's. The front's estimate sees it, and it is the same ESC: both
    axles get the larger share. Two noise-free axles (the smooth motion alone) still give exactly 0."""
    from ecu.vcu.control import VcuController
    from ecu.vcu.state import AxleFeedback

    rng = random.Random(7)
    std = cal.wheel_speed_sensor.noise_std_rad_s

    def q(x):
        return round(x / 0.01) * 0.01

    def run(front_noise: bool, rear_noise: bool) -> tuple[float, float, float]:
        vcu = VcuController(cal, lateral=None)
        share = 0.0
        for k in range(150):                      # 1.5 s of 10 ms tasks
            osc = 0.2 * math.sin(2.0 * math.pi * 20.0 * 0.01 * k)     # the rear's 20 Hz difference mode
            fl = 10.0 + 0.02 * k + (rng.gauss(0.0, std) if front_noise else 0.0)
            fr = 10.0 + 0.02 * k + (rng.gauss(0.0, std) if front_noise else 0.0)
            rl = 10.0 + 0.02 * k + osc + (rng.gauss(0.0, std) if rear_noise else 0.0)
            rr = 10.0 + 0.02 * k + (rng.gauss(0.0, std) if rear_noise else 0.0)
            fb = {"F": AxleFeedback(wheel_speed_l_rad_s=q(fl), wheel_speed_r_rad_s=q(fr), esc_valid=True),
                  "R": AxleFeedback(wheel_speed_l_rad_s=q(rl), wheel_speed_r_rad_s=q(rr), esc_valid=True)}
            share = vcu._seen_noise_share(fb)
        return share, vcu.wheel_noise["F"].share(), vcu.wheel_noise["R"].share()

    share, front, rear = run(True, True)
    assert rear == 0.0 < front                    # the rear's own estimate is masked, the front's is not
    assert share == front                         # both axles' guards act on the ESC's noise
    assert run(False, False)[0] == 0.0


def test_vcu_axle_slip_takes_the_mean_of_two_noisy_wheels_alike(cal):
    """With the noise seen, two wheels within share x 3 sigma of their slip difference's noise give
    the axle their mean (the higher of two noisy readings of one slip is biased up by 0.4 sigma_d), a
    wider difference the higher one less that half-width (continuous); no noise seen: the slip given,
    bit for bit (every noise-free trace as before)."""
    from ecu.vcu.control import VcuController

    vcu = VcuController(cal, lateral=None)
    sigma_d = vcu.axle_slip_noise_m_s / cal.slip.axle_slip_noise_sigmas   # m/s (slip at 1 m/s)
    sensor = cal.wheel_speed_sensor
    sample_std = math.sqrt(sensor.noise_std_rad_s ** 2 + sensor.resolution_rad_s ** 2 / 12.0)
    assert sigma_d == pytest.approx(cal.vehicle.wheel_radius_m * math.sqrt(2.0) * sample_std)
    width = vcu.axle_slip_noise_m_s                    # share 1, walking pace (floor speed 1 m/s)
    assert vcu._axle_slip(0.031, [0.031, 0.027], 0.4, 0.0) == 0.031
    assert vcu._axle_slip(0.031, [0.031, 0.027], 0.4, 1.0) == pytest.approx(0.029)
    assert vcu._axle_slip(0.2, [0.2, 0.02], 0.4, 1.0) == pytest.approx(0.2 - 0.5 * width)
    assert vcu._axle_slip(0.025, [0.031, 0.027], 0.4, 1.0) == 0.025     # the limited slip's choice stays
    # at speed the slip noise is smaller: the width with it
    assert vcu._axle_slip(0.05, [0.05, 0.04], 20.0, 1.0) == pytest.approx(0.05 - 0.5 * width / 20.0)


@pytest.mark.slow
def test_a_noisy_ice_launch_keeps_its_rear_whose_own_noise_estimate_is_masked(tmp_path):
    """Seed 32 over 1.5 s: the rear axle's SeenNoise read 0 from the press on (its wheels' difference
    oscillation masked it) while the front's read the model's noise. Without the noise seen the rear's
    walking-pace regulation let go on the ratio test, the limited slip shifted 124 N on uniform ice at
    0.9-1.0 s and the favoured wheel spun to slip 0.42 at 1.1 s, the other braked to -0.125 (launch-low-mu's
    criteria 0.3 and -0.1). With the ESC's noise seen on either axle taken for both: 0.07 / -0.026."""
    limits = _launch_limits()
    run = run_bench("launch-low-mu", out_dir=tmp_path / "run", channel="noisy-axle-32", duration_s=1.5,
                    seed=32, noise=True)
    s = run.summary
    assert s["completed"], s.get("failure")
    assert s["max_slip_rear"] <= limits["max_slip_rear"], s["max_slip_rear"]
    assert s["launch_min_slip"] >= limits["launch_min_slip"], s["launch_min_slip"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [24, 27])
def test_a_noisy_ice_launch_keeps_its_slip_band_after_walking_pace(tmp_path, seed):
    """Seeds 24 and 27 over 2 s: just past the walking-pace hand-over (3-4 m/s) the engaged limiter
    regulated the higher of the rear's two noisy wheel slips; a dip of that reading let the fuzzy rate
    raise the force 85 N over the capacity and the rear overshot to 0.069 / 0.067 (band 0.057 / 0.056 from
    1.5 s after the press, criterion 0.05). On the two wheels' mean within the noise: 0.029 / 0.029."""
    limits = _launch_limits()
    run = run_bench("launch-low-mu", out_dir=tmp_path / "run", channel=f"noisy-band-{seed}", duration_s=2.0,
                    seed=seed, noise=True)
    s = run.summary
    assert s["completed"], s.get("failure")
    assert s["launch_slip_band"] <= limits["launch_slip_band"], (seed, s["launch_slip_band"])
