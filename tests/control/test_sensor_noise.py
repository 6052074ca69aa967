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
