"""The lateral chain's yaw-rate error dead band on a straight (ecu.control.lateral.dead_band):
the yaw-moment command does not follow the IMU's noise when the car drives straight, acts on a
yaw error beyond it, and is untouched in a turn."""
import math

import msgspec
import numpy as np
import pytest

from ecu.control.lateral.calibration import load_lateral_calibration
from ecu.control.lateral.chain import LateralChain, LateralOptions
from ecu.control.lateral.dead_band import StraightDeadBand
from ecu.control.sensor_noise import sample_std
from ecu.vcu.state import VcuInputs

CAL = load_lateral_calibration()
NO_BAND = msgspec.structs.replace(CAL, yaw_dead_band=msgspec.structs.replace(CAL.yaw_dead_band, n_sigma=0.0))
SIGMA = sample_std(CAL.yaw_rate_sensor.noise_std_rad_s, CAL.yaw_rate_sensor.resolution_rad_s)


def run_chain(cal, yaw_rates, sw_rad=0.0, vx=15.0, controller="wosa"):
    ch = LateralChain(cal, LateralOptions(controller=controller))
    return np.array([ch.step(VcuInputs(steering_wheel_angle_rad=sw_rad, sas_valid=True, yaw_rate_rad_s=float(r),
                                       imu_valid=True), vx).mz_cmd_nm for r in yaw_rates])


def imu_noise(n, seed, scale=1.0):
    s = CAL.yaw_rate_sensor
    x = np.random.default_rng(seed).normal(0.0, scale * s.noise_std_rad_s, n)
    return np.round(x / s.resolution_rad_s) * s.resolution_rad_s


def band_after(samples):
    band = StraightDeadBand.from_calibration(CAL)
    for r in samples:
        band.step(float(r), 0.0, 0.0, CAL.ts_s)
    return band


def test_the_band_is_three_sigma_of_the_noise_seen_at_most_the_imu_model():
    assert StraightDeadBand.from_calibration(NO_BAND) is None
    full = 3.0 * SIGMA
    assert 0.0055 < full < 0.0065
    seen = band_after(imu_noise(500, 1)).width_rad_s            # the model's noise: ~3 sigma
    assert 0.8 * full < seen <= full, (seen, full)
    assert band_after(imu_noise(500, 2, scale=10.0)).width_rad_s == pytest.approx(full)   # capped
    quiet = band_after(np.linspace(0.0, 0.01, 500)).width_rad_s   # a noise-free IMU: no band
    assert quiet < 0.05 * full, quiet


@pytest.mark.parametrize("controller", ["wosa", "flc", "smc"])
def test_the_yaw_moment_ignores_the_imu_noise_on_a_straight(controller):
    noise = imu_noise(1000, 3)
    with_band = run_chain(CAL, noise, controller=controller)[100:]
    without = run_chain(NO_BAND, noise, controller=controller)[100:]
    assert without.std() > 20.0, without.std()
    assert with_band.std() < 0.1 * without.std(), (with_band.std(), without.std())   # FLC: the Vy estimate


def test_a_real_yaw_error_on_the_straight_is_still_corrected():
    """A yaw disturbance beyond the band (split friction, a gust) on the noisy straight: the
    counter-moment is the controller's for the part beyond the band."""
    r = 0.02 + imu_noise(600, 4)
    with_band = run_chain(CAL, r)[300:].mean()
    without = run_chain(NO_BAND, r)[300:].mean()
    assert with_band < -300.0
    assert with_band == pytest.approx(without * (0.02 - 3.0 * SIGMA) / 0.02, rel=0.15)


def test_a_noise_free_imu_gets_the_plain_command():
    """The shipped scenarios run without noise: a small yaw error there is corrected as before."""
    r = np.full(300, 0.003)
    assert np.allclose(run_chain(CAL, r), run_chain(NO_BAND, r), rtol=0.0, atol=1e-9)


def test_no_band_in_a_turn():
    """The driver steers: the band is gone from the first step and the command is the plain one."""
    r = 0.05 + imu_noise(300, 5)
    assert np.array_equal(run_chain(CAL, r, sw_rad=math.radians(30.0)),
                          run_chain(NO_BAND, r, sw_rad=math.radians(30.0)))


@pytest.mark.slow
def test_a_noisy_straight_ice_launch_keeps_its_yaw_moment_and_traction(tmp_path):
    """launch-low-mu with the sensors' noise on (seed 11), the whole pedal-on phase (6.2 s, virtual
    clock). Before the band the WOSA's Mz swung 147 N m std on the straight from 3 s on (the yaw loop
    rang at 2-5 Hz on the IMU noise), the TV forces scattered the wheel slips and the launch carried
    0.916 mu m g against the scenario's 0.93 (16 of 16 seeds 0.88-0.92)."""
    from hil_sim.campaign.runs import run_bench
    from hil_sim.scenario import load_scenario

    run = run_bench("launch-low-mu", out_dir=tmp_path / "run", channel="noisy-straight-mz", duration_s=6.2,
                    seed=11, noise=True)
    assert run.summary["completed"], run.summary.get("failure")
    t, mz = run.signal("VCU_Lateral.MzCmd")
    spread = float(mz[t >= 3.0].std())
    assert spread < 30.0, spread
    limits = {c.metric: c.value for c in load_scenario("launch-low-mu").pass_criteria}
    assert run.summary["launch_traction_mu_share"] >= limits["launch_traction_mu_share"], \
        run.summary["launch_traction_mu_share"]
