"""The VCU's wheel-speed noise model (ecu/control/sensor_noise.py)."""
import math

import numpy as np
import pytest

from ecu.control.sensor_noise import predicted_noise_gain, sample_std


def test_sample_std_adds_the_quantisation():
    assert sample_std(0.02, 0.0) == pytest.approx(0.02)
    assert sample_std(0.0, 0.01) == pytest.approx(0.01 / math.sqrt(12.0))
    assert sample_std(0.02, 0.01) == pytest.approx(math.hypot(0.02, 0.01 / math.sqrt(12.0)))


def test_predicted_noise_gain_matches_the_filter_run_on_white_noise():
    """x + T_p lowpass(dx/dt) run on white noise (the form of SlipLimiter / TvLimitedSlip): its standard
    deviation is the gain times the noise's; without prediction the gain is 1."""
    ts, tau, tp = 0.01, 0.02, 0.03
    rng = np.random.default_rng(0)
    x = rng.standard_normal(200_000)
    a = 1.0 - math.exp(-ts / tau)
    y, prev, out = 0.0, 0.0, np.empty_like(x)
    for k, v in enumerate(x):
        y += a * ((v - prev) / ts - y)
        prev = v
        out[k] = v + tp * y
    assert np.std(out[100:]) == pytest.approx(predicted_noise_gain(ts, tau, tp), rel=0.01)
    assert predicted_noise_gain(ts, tau, 0.0) == pytest.approx(1.0)
    assert predicted_noise_gain(ts, tau, tp) > 2.0                # the prediction amplifies the noise


def _seen(samples, cal_sensor=(0.02, 0.01)):
    from ecu.control.sensor_noise import SeenNoise
    est = SeenNoise(1.0, 0.01, 0.5, 0.7)
    for v in samples:
        est.update(float(v))
    return est, est.share(sample_std(*cal_sensor))


@pytest.mark.parametrize("motion", ["rest", "ramp", "launch", "oscillation"])
def test_the_seen_noise_is_the_sensor_noise_not_the_wheels_motion(motion):
    """SeenNoise measures white noise from the samples (the second differences' lag-one and -two products)
    under the wheel's own motion; a noise-free quantised wheel shows none of it, so its share is
    exactly 0 (a 20 Hz wheel/shaft oscillation included). A large oscillation masks the noise (its
    positive product): the estimate then reads less noise, never more."""
    t = np.arange(600) * 0.01
    true = {"rest": 0.0 * t, "ramp": 30.0 * t, "launch": 3.0 * t ** 2,
            "oscillation": 10.0 + 0.5 * np.sin(2 * np.pi * 20.0 * t)}[motion]
    noise = np.random.default_rng(7).normal(0.0, 0.02, t.size)
    est, share = _seen(np.round((true + noise) / 0.01) * 0.01)
    if motion == "oscillation":
        assert est.sigma < 0.02
    else:
        assert est.sigma == pytest.approx(0.02, rel=0.25), est.sigma
        assert share > 0.9
    clean, clean_share = _seen(np.round(true / 0.01) * 0.01)
    assert clean.sigma < 0.5 * 0.02 and clean_share == 0.0, clean.sigma


def test_a_quantised_value_flipping_every_sample_is_not_noise():
    """The worst a noise-free quantised signal can show: one step up and down on every sample
    (sigma_seen = the resolution, 0.48 of the model's noise): under the floor share, none seen."""
    est, share = _seen(0.005 + 0.01 * (np.arange(300) % 2))
    assert est.sigma == pytest.approx(0.01, rel=0.05)
    assert share == 0.0


def test_the_held_noise_decays_by_the_model_std_in_hold_s():
    """``hold_s``: the share is of the seen sigma held, falling by the model's std in hold_s once the
    samples show none (a motion masking the noise); without a hold it is the seen sigma itself."""
    from ecu.control.sensor_noise import SeenNoise
    model = 0.03
    held = SeenNoise(1.0, 0.01, 0.5, 0.7, model_std=model, hold_s=1.0)
    plain = SeenNoise(1.0, 0.01, 0.5, 0.7, model_std=model)
    rng = np.random.default_rng(2)
    for v in rng.normal(0.0, model, 500):
        held.update(float(v))
        plain.update(float(v))
    assert held.share() == plain.share() > 0.9 and held.held == pytest.approx(held.sigma, rel=0.2)
    top = held.held
    held.cov1 = held.cov2 = plain.cov1 = plain.cov2 = 0.0          # the noise masked from now on
    for k in range(50):                                         # 0.5 s of a smooth signal (a = 0)
        held.update(0.1 * k)
        plain.update(0.1 * k)
    assert held.held == pytest.approx(top - 0.5 * model)
    assert plain.share() == 0.0 and held.share() > 0.0
