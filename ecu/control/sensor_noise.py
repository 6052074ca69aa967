"""The VCU's model of its wheel-speed sensors' noise, and what it becomes in a filtered signal.

The ESC sends each wheel speed with white measurement noise of standard deviation
``[wheel_speed_sensor] noise_std_rad_s`` quantised to ``resolution_rad_s`` (the DBC's 0.01 rad/s:
uniform quantisation error, variance res^2 / 12). A controller input built from the samples by a
linear filter has noise whose standard deviation is the sample noise times the filter's RMS gain
(the square root of the sum of its squared impulse response, white input). The slip controllers
predict their input over the loop delay, x_p = x + T_p dx/dt with dx/dt the sample difference
low-passed (4.8.2), which amplifies the noise about 2.3x at the bench's 10 ms / 20 ms / 30 ms.

At walking pace (V_x under the slip's floor speed) the slip (4.2) is the wheel's speed error in
m/s over 1 m/s, and that noise is of the order of the slip target itself: there a controller that
compares with the target alone acts on the noise (the TV limited slip ratcheted a shift up on
uniform ice, ecu.control.tv_limited_slip). A real traction controller sets its dead band on the
slip speed above the noise the sensor model gives.
"""
from __future__ import annotations

import functools
import math


def sample_std(noise_std: float, resolution: float) -> float:
    """Standard deviation of one sample: the sensor noise and the quantisation error (uniform over
    one resolution step), independent."""
    return math.sqrt(noise_std ** 2 + resolution ** 2 / 12.0)


@functools.lru_cache(maxsize=64)      # a pure function of its numbers; every limited slip at start asks
def predicted_noise_gain(ts_s: float, rate_filter_s: float, prediction_time_s: float,
                         n_samples: int = 2000) -> float:
    """RMS gain of white sample noise through x_p[k] = x[k] + T_p y[k], y the sample difference
    (x[k] - x[k-1]) / ts low-passed with time constant ``rate_filter_s`` (first order, the form of
    `SlipLimiter` and `TvLimitedSlip`; 0: unfiltered): sqrt(sum h_k^2) of its impulse response."""
    a = 1.0 if rate_filter_s <= 0.0 else 1.0 - math.exp(-ts_s / rate_filter_s)
    y, prev, total = 0.0, 0.0, 0.0
    for k in range(n_samples):
        x = 1.0 if k == 0 else 0.0
        y += a * ((x - prev) / ts_s - y)
        prev = x
        total += (x + prediction_time_s * y) ** 2
    return math.sqrt(total)
