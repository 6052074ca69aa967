"""The yaw-rate error dead band of the lateral chain on a straight, sized from the IMU's noise.

On a straight the yaw-rate reference (5.8) is zero and the measured yaw rate is the IMU's white
noise (``[yaw_rate_sensor]``, the plant's sensor model with ``[sensors] noise = true``: 0.002 rad/s
std, 0.0001 rad/s DBC resolution). The yaw-moment controllers act on every sample of it: the WOSA's
(5.21) gain is K = G / (G^2 Q + R) = 45,000 N m per rad/s, so the noise alone is ~90 N m of Mz, and
through the 50-70 ms actuator lag and the driver model the loop rings at 2-5 Hz: on the noisy ice
launch (launch-low-mu, noise on, seed 1) Mz swung 147 N m std and the car's true yaw rate 0.004
rad/s std, the TV forces scattered the wheel slips and the axle slip limiter learned a low
capacity (0.91 mu m g against the criterion 0.93). A production ESC / TV controller ignores a
yaw-rate error within the sensor's noise: here the error e = r - w_ref (w_ref the filtered
reference the controller tracks) within +-n_sigma x the sample std is not acted on, and outside
it only the part beyond (continuous, no step in Mz):

    r_seen = w_ref + e - clip(e, -b, b),   b = share x seen x n_sigma x sigma_r

sigma_seen is the noise the VCU sees: white noise of std sigma makes the second difference
r[k] - 2 r[k-1] + r[k-2] of variance 6 sigma^2, and the car's own yaw motion adds next to nothing
to it in 10 ms (a yaw-rate ramp none at all), so sigma_seen^2 = that squared / 6 low-passed over
``noise_filter_s``, less the DBC quantisation's res^2 / 12 (a noise-free yaw rate that drifts
flips by one step now and then). ``seen`` rises linearly from 0 at sigma_seen = ``noise_floor_share``
x sigma_r to 1 at sigma_r (and stays 1 above: a noisy fault is plausibility's,
ecu/vcu/plausibility.py). A noise-free IMU (the bench's shipped scenarios) shows a few 1e-5 rad/s
in the car's own yaw motion: there the band is 0 and the traces stay bit for bit (friction-drop-turn
moved 5 % in mean traction from a band of 2e-5 rad/s at 0.5 s).

The band is for the straight only: ``share`` is 1 - |w_ref,(5.8)|_held / ``straight_yaw_rate_rad_s``
(clipped to 0..1), with the held value the unlimited reference's magnitude, rising at once and
decaying with ``release_tau_s``: at turn-in the band is gone as the driver steers (the reference
leads the error), and it does not come back at the zero crossings of a lane change. A band in a
turn cost dlc-high-mu 24 % of its yaw-rate MSE (3.18e-4 -> 3.94e-4).
"""
from __future__ import annotations

import math

from ecu.control.sensor_noise import sample_std


class StraightDeadBand:
    """``step(yaw_rate, yaw_rate_ref, yaw_rate_ref_unlimited, ts) -> the yaw rate the controller sees``."""

    def __init__(self, noise_std_rad_s: float, resolution_rad_s: float, n_sigma: float,
                 straight_yaw_rate_rad_s: float, release_tau_s: float, noise_filter_s: float,
                 noise_floor_share: float):
        self.sigma_rad_s = sample_std(noise_std_rad_s, resolution_rad_s)
        self.n_sigma = max(0.0, float(n_sigma))
        self.band_rad_s = self.n_sigma * self.sigma_rad_s       # the widest band (the model's noise)
        self.noise_filter_s = float(noise_filter_s)
        self.quant_var = resolution_rad_s ** 2 / 12.0
        self.noise_floor_share = float(noise_floor_share)
        self.straight_yaw_rate_rad_s = float(straight_yaw_rate_rad_s)
        self.release_tau_s = float(release_tau_s)
        self.reset()

    @classmethod
    def from_calibration(cls, cal) -> "StraightDeadBand | None":
        """The band of a `LateralCalibration` (None when it has no ``[yaw_rate_sensor]`` /
        ``[yaw_dead_band]`` or ``n_sigma`` is 0)."""
        sensor, band = cal.yaw_rate_sensor, cal.yaw_dead_band
        if sensor is None or band is None or band.n_sigma <= 0.0:
            return None
        return cls(sensor.noise_std_rad_s, sensor.resolution_rad_s, band.n_sigma,
                   band.straight_yaw_rate_rad_s, band.release_tau_s, band.noise_filter_s,
                   band.noise_floor_share)

    def reset(self) -> None:
        self.turn_rad_s = 0.0        # |w_ref (5.8)|, held: rises at once, decays with release_tau_s
        self.width_rad_s = 0.0       # the band of the last step
        self.noise_var = 0.0         # (r[k] - 2 r[k-1] + r[k-2])^2 / 6, low-passed
        self._last = None
        self._last2 = None

    def step(self, yaw_rate_rad_s: float, yaw_rate_ref_rad_s: float, yaw_rate_ref_unlimited_rad_s: float,
             ts_s: float) -> float:
        if self._last2 is not None:
            k = min(1.0, ts_s / self.noise_filter_s) if self.noise_filter_s > 0.0 else 1.0
            d2 = yaw_rate_rad_s - 2.0 * self._last + self._last2
            self.noise_var += k * (d2 * d2 / 6.0 - self.noise_var)
        self._last2, self._last = self._last, yaw_rate_rad_s
        decay = math.exp(-ts_s / self.release_tau_s) if self.release_tau_s > 0.0 else 0.0
        self.turn_rad_s = max(abs(yaw_rate_ref_unlimited_rad_s), decay * self.turn_rad_s)
        share = max(0.0, 1.0 - self.turn_rad_s / self.straight_yaw_rate_rad_s)
        seen = math.sqrt(max(0.0, self.noise_var - self.quant_var)) / self.sigma_rad_s if self.sigma_rad_s > 0.0 else 0.0
        lo = self.noise_floor_share
        seen = min(1.0, max(0.0, (seen - lo) / (1.0 - lo))) if lo < 1.0 else float(seen >= 1.0)
        b = self.width_rad_s = share * seen * self.band_rad_s
        if b <= 0.0:
            return yaw_rate_rad_s
        e = yaw_rate_rad_s - yaw_rate_ref_rad_s
        return yaw_rate_ref_rad_s + e - max(-b, min(b, e))
