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

    r_seen = w_ref + e - clip(e, -b, b),   b = share x n_sigma x sigma_r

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
                 straight_yaw_rate_rad_s: float, release_tau_s: float):
        self.band_rad_s = n_sigma * sample_std(noise_std_rad_s, resolution_rad_s) if n_sigma > 0.0 else 0.0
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
                   band.straight_yaw_rate_rad_s, band.release_tau_s)

    def reset(self) -> None:
        self.turn_rad_s = 0.0        # |w_ref (5.8)|, held: rises at once, decays with release_tau_s
        self.width_rad_s = 0.0       # the band of the last step

    def step(self, yaw_rate_rad_s: float, yaw_rate_ref_rad_s: float, yaw_rate_ref_unlimited_rad_s: float,
             ts_s: float) -> float:
        decay = math.exp(-ts_s / self.release_tau_s) if self.release_tau_s > 0.0 else 0.0
        self.turn_rad_s = max(abs(yaw_rate_ref_unlimited_rad_s), decay * self.turn_rad_s)
        share = max(0.0, 1.0 - self.turn_rad_s / self.straight_yaw_rate_rad_s)
        b = self.width_rad_s = share * self.band_rad_s
        if b <= 0.0:
            return yaw_rate_rad_s
        e = yaw_rate_rad_s - yaw_rate_ref_rad_s
        return yaw_rate_ref_rad_s + e - max(-b, min(b, e))
