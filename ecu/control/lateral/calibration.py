"""Loader of the lateral-control calibration, ``ecu/data/lateral.toml``.

`load_lateral_calibration()` returns a `LateralCalibration`: one typed struct per
section for the controllers (read with the typed-config layer, `hil_sim.core.config`:
unknown keys, wrong types, NaN and out-of-range values are one-line errors with the
key path) and the vehicle the VCU's bicycle model uses. The vehicle is NOT in this
file: it is the ECU's one vehicle copy, ``[vehicle]`` of ``ecu/data/calibration.toml``
(`ecu.control.calibration.VehicleCal`), so the VCU's longitudinal and lateral chains
and the MCUs see the same car.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

from ecu.control.calibration import (DEFAULT_PATH as SHARED_CALIBRATION_PATH, CalibrationError,
                                     VehicleCal, load_calibration)
from hil_sim.core.config import (Config, ConfigError, Count, NonNegative, Positive, convert, invalid,
                                 read_toml)

DATA_DIR = Path(__file__).resolve().parents[2] / "data"
DEFAULT_PATH = DATA_DIR / "lateral.toml"

TyreForceLimit = Literal["none", "ay"]


class LateralCalibrationError(ValueError):
    """A lateral calibration file is missing a key or has a bad value."""


class LateralCal(Config):
    task_period_s: Positive
    min_speed_on_m_s: NonNegative
    min_speed_off_m_s: NonNegative
    mz_ramp_time_s: NonNegative
    mz_max_nm: Positive
    sideslip_damping_nm_s: NonNegative = 0.0   # steering lost, IMU valid: Mz = this (Ay/Vx - r)

    def __post_init__(self):
        if self.min_speed_off_m_s > self.min_speed_on_m_s:
            raise invalid("min_speed_off_m_s", f"a number <= min_speed_on_m_s = {self.min_speed_on_m_s:g}",
                          self.min_speed_off_m_s)


class YawReferenceCal(Config):
    vx_floor_m_s: Positive
    limit_mode: Literal["ay", "friction"]
    ay_filter_tau_s: NonNegative
    ay_limit_gain: NonNegative
    ay_limit_offset_m_s2: NonNegative
    mu_assumed: Positive
    friction_margin: Positive
    gravity_m_s2: Positive
    ref_filter_tau_s: NonNegative
    ref_dot_filter_tau_s: NonNegative


class WosaLatCal(Config):
    q: NonNegative
    r: NonNegative


class NlmpcCal(Config):
    prediction_horizon: Count
    control_horizon: Count
    q: NonNegative
    r: NonNegative
    r_abs: NonNegative
    late_policy: Literal["use", "fallback"]     # for a solve that used up max_iter (no time budget)
    max_iter: Count
    fallback: Literal["shift", "wosa"]
    actuator_tau_s: NonNegative = 0.0

    def __post_init__(self):
        if self.control_horizon > self.prediction_horizon:
            raise invalid("control_horizon", f"an integer <= prediction_horizon = {self.prediction_horizon}",
                          self.control_horizon)


class TyreForceLimitCal(Config):
    """FLC and SMC: the yaw-rate demand bounded by what the tyres can carry ("ay": |Ay| based)."""

    tyre_force_limit: TyreForceLimit = "none"
    tyre_force_limit_gain: NonNegative = 1.5
    tyre_force_limit_offset_m_s2: NonNegative = 1.0


class FlcCal(TyreForceLimitCal, kw_only=True):
    k_per_s: Positive
    ref_dot_feedforward: bool


class SmcCal(TyreForceLimitCal, kw_only=True):
    epsilon_rad_s2: NonNegative
    k_per_s: Positive
    boundary_layer_rad_s: Positive


class VyObserverCal(Config):
    q: NonNegative
    r: NonNegative
    leak_tau_s: NonNegative
    beta_max_rad: Positive
    vx_min_m_s: NonNegative


class TvAllocationCal(Config):
    mz_split: str
    surface: str


class YawRateSensorCal(Config):
    """The VCU's model of the IMU yaw rate (ecu.control.lateral.dead_band)."""
    noise_std_rad_s: NonNegative
    resolution_rad_s: NonNegative


class YawDeadBandCal(Config):
    n_sigma: NonNegative                      # band = n_sigma x the yaw-rate sample std (0: off)
    straight_yaw_rate_rad_s: Positive         # |w_ref (5.8)| at which the band is gone
    release_tau_s: NonNegative                # decay of the held |w_ref| (the band comes back)
    noise_filter_s: NonNegative               # low pass of the seen noise variance
    noise_floor_share: NonNegative            # seen noise under this share of the model's: no band


class LateralFile(Config):
    """The sections of ``lateral.toml``."""

    lateral: LateralCal
    yaw_reference: YawReferenceCal
    wosa: WosaLatCal
    nlmpc: NlmpcCal
    flc: FlcCal
    smc: SmcCal
    vy_observer: VyObserverCal
    tv_allocation: TvAllocationCal
    yaw_rate_sensor: YawRateSensorCal | None = None
    yaw_dead_band: YawDeadBandCal | None = None


class LateralCalibration(LateralFile, kw_only=True):
    """The sections of ``lateral.toml`` and the ECU's vehicle."""

    vehicle: VehicleCal
    source: str = ""
    vehicle_source: str = ""

    @property
    def ts_s(self) -> float:
        return float(self.lateral.task_period_s)


def load_lateral_calibration(path: str | Path | None = None, vehicle: VehicleCal | None = None,
                             calibration_path: str | Path | None = SHARED_CALIBRATION_PATH
                             ) -> LateralCalibration:
    """Read ``lateral.toml`` (or `path`); the vehicle is `vehicle`, else ``[vehicle]`` of the
    ECU calibration file `calibration_path` (default ``ecu/data/calibration.toml``)."""
    path = Path(path) if path is not None else DEFAULT_PATH
    try:
        sections = convert(read_toml(path, "lateral calibration file"), LateralFile, str(path))
    except ConfigError as exc:
        raise LateralCalibrationError(str(exc)) from None
    vehicle_source = "<given>"
    if vehicle is None:
        try:
            vehicle = load_calibration(calibration_path).vehicle
        except CalibrationError as exc:
            raise LateralCalibrationError(str(exc)) from None
        vehicle_source = str(calibration_path)
    return LateralCalibration(vehicle=vehicle, source=str(path), vehicle_source=vehicle_source,
                              **{f: getattr(sections, f) for f in LateralFile.__struct_fields__})
