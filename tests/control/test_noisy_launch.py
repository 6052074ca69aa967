"""The ice launch with the sensors' noise on (the scenario override ``noise = true``): the traction
control keeps the four wheels together. With the TV limited slip's request feed-forward on
(`[tv_lsd] request_feedforward`), noise started a small shift and the feed-forward then sent
every rise of the axle request to the favoured wheel: one wheel per axle spun diagonally for
seconds (57 vs 18 rad/s at 3 s) and the VCU stored wheel-speed plausibility DTCs."""
from __future__ import annotations

import numpy as np
import pytest

from hil_sim.campaign.runs import run_bench


@pytest.mark.slow
def test_a_noisy_ice_launch_spins_no_wheel_away(tmp_path):
    run = run_bench("launch-low-mu", out_dir=tmp_path / "run", channel="noisy-launch", duration_s=4.0, seed=1,
                    noise=True)
    assert run.summary["completed"], run.summary.get("failure")
    speeds = {}
    for axle in ("F", "R"):
        t, left = run.signal(f"ESC_WheelSpeeds_{axle}.WheelSpeedL")
        _, right = run.signal(f"ESC_WheelSpeeds_{axle}.WheelSpeedR")
        speeds[axle] = (t, left, right)
    for axle, (t, left, right) in speeds.items():
        late = t >= 2.5                       # past walking pace: the shift's feed-forward acts at speed
        spread = np.abs(left[late] - right[late]) / np.maximum(0.5 * (left[late] + right[late]), 1.0)
        assert spread.max() < 0.5, (axle, float(spread.max()))
    assert [e.get("code") for e in run.dtc_events(node="VCU")] == []


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 3, 6])
def test_a_noisy_ice_launch_keeps_its_slip_criteria(tmp_path, seed):
    """launch-low-mu's own peak-slip criteria (``[pass] max_slip_front`` / ``max_slip_rear``, t > 0.5 s)
    with the sensors' noise on, over the walking-pace part of the launch (2 s), and the launch carries
    at least 0.75 mu m g there (the pedal's ramp included). Before the noise model
    ([wheel_speed_sensor], ecu.control.sensor_noise) the walking-pace width 0.03 m/s of the limited
    slip was under the noise of its predicted wheel-speed difference (0.021 m/s std): noise ratcheted
    a shift up on uniform ice and the favoured wheel spun (peak slip 1.35 / 1.60 at seed 1, 2.51 front
    at seed 3) while the axle limiter regulated the other one; at seed 6 the limiter had also engaged
    on one noisy sample at the press (71 N carried), and its friction estimate then held the launch
    near 440 N to 3 m/s (0.65 mu m g over the 2 s on main, 2.04 rear peak slip)."""
    from hil_sim.scenario import load_scenario

    limits = {c.metric: c.value for c in load_scenario("launch-low-mu").pass_criteria}
    run = run_bench("launch-low-mu", out_dir=tmp_path / "run", channel=f"noisy-slip-{seed}", duration_s=2.0,
                    seed=seed, noise=True)
    s = run.summary
    assert s["completed"], s.get("failure")
    for metric in ("max_slip_front", "max_slip_rear"):
        assert s[metric] <= limits[metric], (seed, metric, s[metric])
    assert s["launch_traction_mu_share"] >= 0.75, (seed, s["launch_traction_mu_share"])


@pytest.mark.slow
def test_a_noisy_ice_launch_keeps_the_wheels_of_an_axle_together(tmp_path):
    """Seed 14 of the noisy ice launch over its walking pace (1.2 s): with no F_TV asked the TV motors
    idle on the sensors' noise ([mcu_tv] idle_share, ecu.control.motor_tv). Before, the TV WOSA
    regulated the shaft difference force to 0 on the noisy wheel speeds (TV torque 0.4-3.5 N m std):
    the front wheels drifted apart (0.54 rad/s std of their difference over 0.45-1 s), the limited slip
    shifted on that (up to 971 N), the front right spun to slip 0.33 at 0.8 s and the front left was
    braked to -0.21 at 0.93 s (launch-low-mu's criteria: 0.3, -0.1)."""
    from hil_sim.scenario import load_scenario

    limits = {c.metric: c.value for c in load_scenario("launch-low-mu").pass_criteria}
    run = run_bench("launch-low-mu", out_dir=tmp_path / "run", channel="noisy-tv-idle", duration_s=1.2, seed=14,
                    noise=True)
    s = run.summary
    assert s["completed"], s.get("failure")
    for axle, (left, right) in (("f", ("fl", "fr")), ("r", ("rl", "rr"))):
        t, wl = run.truth(f"wheel_speed_{left}_rad_s")
        _, wr = run.truth(f"wheel_speed_{right}_rad_s")
        late = t >= 0.3
        assert np.std(wl[late] - wr[late]) < 0.05, (axle, float(np.std(wl[late] - wr[late])))
    for metric in ("max_slip_front", "max_slip_rear"):
        assert s[metric] <= limits[metric], (metric, s[metric])
    assert s["launch_min_slip"] >= limits["launch_min_slip"], s["launch_min_slip"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 15])
def test_a_noisy_ice_launch_engages_its_slip_limiter_on_the_tyres_not_on_a_noisy_sample(tmp_path, seed):
    """Seeds 2 and 15 of the noisy ice launch over the walking pace (1.5 s): with the wheel-speed noise
    seen by the VCU (``[slip] engage_noise_road_n``, SeenNoise held ``noise_hold_s``) the slip limiter
    engages once the tyres carry 1000 N. Before, one noisy sample engaged it at 698 N (seed 2, front)
    and 908 N (seed 15, rear) carried, tyres still linear: the capacity learnt there gave a slip target
    of 0.017 and the walking-pace regulation held that axle near 1250 N until ~1.5 s (0.734 / 0.703 mu m g
    over the 1.5 s, 0.825 / 0.791 now; the whole launch 0.925 / 0.914 -> 0.950 / 0.940, criterion 0.93)."""
    from hil_sim.scenario import load_scenario

    limits = {c.metric: c.value for c in load_scenario("launch-low-mu").pass_criteria}
    run = run_bench("launch-low-mu", out_dir=tmp_path / "run", channel=f"noisy-engage-{seed}", duration_s=1.5,
                    seed=seed, noise=True)
    s = run.summary
    assert s["completed"], s.get("failure")
    assert s["launch_traction_mu_share"] >= 0.77, (seed, s["launch_traction_mu_share"])
    for metric in ("max_slip_front", "max_slip_rear"):
        assert s[metric] <= limits[metric], (seed, metric, s[metric])
    assert s["launch_min_slip"] >= limits["launch_min_slip"], (seed, s["launch_min_slip"])
