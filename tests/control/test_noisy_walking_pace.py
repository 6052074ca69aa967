"""The noisy ice launch's walking pace (launch-low-mu, ``noise = true``): the axle limiter's walking-pace
regulation ([slip] launch_regulation_*) keeps holding the wheels' speed after the first cut while the
sensors' noise is all that tells the two wheels apart ([slip] launch_regulation_noise_sigmas,
ecu.vcu.control._wheels_alike)."""
from __future__ import annotations

import pytest

from hil_sim.campaign.runs import run_bench


@pytest.mark.slow
@pytest.mark.parametrize("seed", [12, 16])
def test_a_noisy_ice_launch_keeps_its_wheels_off_the_backwards_slip_after_the_first_cut(tmp_path, seed):
    """launch-low-mu's lowest-slip criterion (``[pass] min_launch_min_slip``: -0.1) and its peak slips over
    the first second with the sensors' noise on. Before, the wheels-alike test of the walking-pace
    regulation (the lower slip >= 0.5 x the higher, no TV shift) failed on the noise after the first
    saturation (two slips near 0 or both negative; a few N of shift the noise started), the regulation
    let go and the fuzzy rate's force, under what the tyres' tread still carried, drove the front wheels
    backwards: -0.126 and -0.149 at 0.6-0.7 s for seeds 12 and 16 (-0.031 and -0.036 now)."""
    from hil_sim.scenario import load_scenario

    limits = {c.metric: c.value for c in load_scenario("launch-low-mu").pass_criteria}
    run = run_bench("launch-low-mu", out_dir=tmp_path / "run", channel=f"noisy-walk-{seed}", duration_s=1.0,
                    seed=seed, noise=True)
    s = run.summary
    assert s["completed"], s.get("failure")
    assert s["launch_min_slip"] >= limits["launch_min_slip"], (seed, s["launch_min_slip"])
    for metric in ("max_slip_front", "max_slip_rear"):
        assert s[metric] <= limits[metric], (seed, metric, s[metric])
