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


def difference_std(sensor) -> float:
    """Standard deviation of one sample of a left-right wheel-speed difference [rad/s] (two
    independent sensors of the model `sensor`, a WheelSpeedSensorCal); 0 without a sensor model."""
    return math.sqrt(2.0) * sample_std(sensor.noise_std_rad_s, sensor.resolution_rad_s) if sensor is not None else 0.0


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


class SeenNoise:
    """The white noise a controller sees in one sampled signal, measured from the samples alone.

    White noise of standard deviation sigma makes the second differences a[k] = x[k] - 2 x[k-1] +
    x[k-2] correlate at lags one and two: E[a[k] a[k-1]] = -4 sigma^2, E[a[k] a[k-2]] = +sigma^2. The
    signal's own motion, smooth at the sampling rate, does not show that pattern: a ramp gives a = 0,
    a steady acceleration a constant (both products positive), an oscillation at f a lag-one
    correlation cos(2 pi f ts) (positive under a quarter of the sample rate, the 15-25 Hz
    wheel/shaft oscillation included) and a lag-two one cos(4 pi f ts) (negative from an eighth to
    three eighths of it). So

        sigma_seen^2 = max(0, min(-c1 / 4, c2)),   c_j = a[k] a[k-j] low-passed over ``filter_s``,

    is the noise and not the motion (a[k]^2 / 6 alone, which the yaw dead band uses, reads a wheel's
    oscillation as noise; the lag-one product alone read 0.65 of the model's noise in the ice wheel's
    spin-up on split friction, noise-free). A large motion masks the noise: the estimate then reads
    less noise, never more. A noise-free quantised signal shows at most one resolution step (a value
    flipping between two steps on every sample: sigma_seen = res). ``share(model_std)`` is 0 under
    ``floor_share`` x the model's standard deviation and 1 from ``full_share`` x it, linear between:
    with the floor above what quantisation shows, a noise-free sensor gives exactly 0.

    ``hold_s`` > 0: the share is of the seen noise held, decaying by ``model_std`` in ``hold_s``
    (one decay step per update): the sensor's noise does not go away while a motion masks it (the
    VCU's slip limiter: the launch's spin-up masked the estimate at the noisy engagements of the
    ice launch, seeds 2 and 15). 0: not held (``held`` is ``sigma``)."""

    def __init__(self, filter_s: float, ts_s: float, floor_share: float, full_share: float,
                 model_std: float = 0.0, hold_s: float = 0.0):
        self.k = 1.0 if filter_s <= 0.0 else min(1.0, ts_s / filter_s)
        self.floor_share = float(floor_share)
        self.full_share = max(float(full_share), self.floor_share + 1e-9)
        self.model_std = float(model_std)
        self.decay = model_std * ts_s / hold_s if hold_s > 0.0 else math.inf   # per update
        self.reset()

    @classmethod
    def from_cal(cls, c, ts_s: float, model_std: float) -> "SeenNoise":
        """From a calibration section with ``noise_filter_s``, ``noise_floor_share``,
        ``noise_full_share`` and ``noise_hold_s`` ([slip], [mcu_tv]); ``model_std``: the sensor
        model's standard deviation of the signal (e.g. `difference_std`)."""
        return cls(c.noise_filter_s, ts_s, c.noise_floor_share, c.noise_full_share, model_std, c.noise_hold_s)

    def reset(self) -> None:
        self.cov1 = 0.0                # a[k] a[k-1], low-passed
        self.cov2 = 0.0                # a[k] a[k-2], low-passed
        self.n = 0                     # product pairs so far
        self.held = 0.0                # the seen sigma, held (hold_s)
        self._x1 = self._x2 = self._a1 = self._a2 = None

    def update(self, x: float) -> None:
        """One fresh sample. The first products are averaged (gain 1/n until the filter's own is
        larger): the estimate is unbiased from the start (from rest, before a launch)."""
        if self._x2 is not None:
            a = x - 2.0 * self._x1 + self._x2
            if self._a2 is not None:
                self.n += 1
                k = max(self.k, 1.0 / self.n)
                self.cov1 += k * (a * self._a1 - self.cov1)
                self.cov2 += k * (a * self._a2 - self.cov2)
            self._a2, self._a1 = self._a1, a
        self._x2, self._x1 = self._x1, x
        if self.decay != math.inf:
            self.held = max(self.sigma, self.held - self.decay)

    @property
    def variance(self) -> float:
        return max(0.0, min(-0.25 * self.cov1, self.cov2))

    @property
    def sigma(self) -> float:
        return math.sqrt(self.variance)

    def share(self, model_std: float | None = None, sigma: float | None = None) -> float:
        """0 .. 1: how much of the model's noise (``model_std``, default the one given) is seen
        (``sigma``, default the held one with ``hold_s``, else the seen one)."""
        model_std = self.model_std if model_std is None else model_std
        if model_std <= 0.0:
            return 0.0
        if sigma is None:
            sigma = self.held if self.decay != math.inf else self.sigma
        x = (sigma / model_std - self.floor_share) / (self.full_share - self.floor_share)
        return min(1.0, max(0.0, x))
