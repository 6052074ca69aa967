"""Plant parameters: `plant/data/vehicle.toml` read into frozen dataclasses.

`load_params(path=None) -> VehicleParams`. Values come from the data file (each
with its source there), read with the typed-config layer (`hil_sim.core.config`: unknown
keys, wrong types, NaN and out-of-range values are `ParamsError`, one line with the key
path); this module only adds the derived constants:

- static wheel loads Fz = m g (b or a) / (2 L);
- the Magic-Formula peak abscissa x_pk solving x - E (x - atan x) = tan(pi / (2 C))
  (where sin(C atan(.)) = 1), so the peak slip is x_pk / B;
- c_ky per axle, solved from 2 c_ky sin(2 atan(Fz_static / (p Fz0))) = C_axle so that the
  AXLE cornering stiffness at static load equals docs/vehicle.md's Cf, Cr exactly.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Literal

from hil_sim.core.config import (Config, ConfigError, Count, Fraction, NonNegative, Positive, convert,
                                 read_toml, replace)

DATA_FILE = Path(__file__).resolve().parent / "data" / "vehicle.toml"


class BodyParams(Config):
    mass_kg: Positive
    yaw_inertia_kg_m2: Positive
    cg_to_front_axle_m: Positive
    cg_to_rear_axle_m: Positive
    track_m: Positive
    cg_height_m: Positive
    width_m: Positive
    front_overhang_m: NonNegative
    rear_overhang_m: NonNegative
    drag_area_m2: NonNegative
    air_density_kg_m3: NonNegative
    rolling_resistance: NonNegative
    rolling_resistance_speed_m_s: NonNegative
    roll_stiffness_front_share: Fraction
    load_transfer_time_constant_s: NonNegative
    steering_ratio: Positive
    gravity_m_s2: Positive

    @property
    def wheelbase_m(self) -> float:
        return self.cg_to_front_axle_m + self.cg_to_rear_axle_m

    @property
    def static_load_front_wheel_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2 * self.cg_to_rear_axle_m / (2.0 * self.wheelbase_m)

    @property
    def static_load_rear_wheel_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2 * self.cg_to_front_axle_m / (2.0 * self.wheelbase_m)


class TyreParams(Config):
    radius_m: Positive
    nominal_load_n: Positive
    peak_mu_load_sensitivity: float
    long_stiffness_per_load: Positive
    long_stiffness_load_sens: float
    long_shape_c: Positive
    long_curvature_e: float
    front_axle_cornering_stiffness_n_rad: Positive
    rear_axle_cornering_stiffness_n_rad: Positive
    cornering_stiffness_peak_load_factor: Positive
    lat_shape_c: Positive
    lat_curvature_e: float
    long_relaxation_length_m: Positive
    lat_relaxation_length_m: Positive
    slip_floor_speed_m_s: Positive
    long_slip_damping_time_s: NonNegative
    lat_slip_damping_time_s: NonNegative
    lat_slip_damping_fade_speed_m_s: NonNegative
    long_relaxation_min_time_s: Positive
    # derived (plant/params.py)
    long_peak_x: float = 0.0       # x_pk of the longitudinal shape (B kappa at the peak)
    lat_peak_x: float = 0.0        # x_pk of the lateral shape
    c_ky_front_n_rad: float = 0.0  # per TYRE, see module docstring
    c_ky_rear_n_rad: float = 0.0


class EawdParams(Config):
    rho: Positive
    tv_ratio: Positive
    wheel_inertia_kg_m2: Positive
    half_shaft_stiffness_nm_rad: Positive
    half_shaft_damping_nms_rad: NonNegative

    @property
    def sun_to_carrier(self) -> float:
        """rho / (1 + rho) of (2.1), (2.11): carrier speed per sun (traction motor) speed."""
        return self.rho / (1.0 + self.rho)


class MotorParams(Config):
    max_torque_nm: Positive
    max_power_w: Positive
    max_speed_rad_s: Positive
    inertia_kg_m2: Positive
    torque_time_constant_s: Positive


class InverterParams(Config):
    cmd_timeout_cycles: Count
    trac_ramp_rate_nm_s: Positive
    tv_ramp_rate_nm_s: Positive


class IntegratorParams(Config):
    method: Literal["rk2", "rk4"]
    outer_step_s: Positive
    substeps: Count


class DriverParams(Config):
    speed_kp_pct_per_m_s: NonNegative
    speed_ki_pct_per_m: NonNegative
    preview_time_s: NonNegative
    preview_min_m: NonNegative
    feedforward_time_s: NonNegative
    error_gain: NonNegative
    yaw_rate_gain: NonNegative
    steer_rate_limit_deg_s: NonNegative
    steer_lag_s: NonNegative
    max_steering_wheel_deg: NonNegative
    pedal_full_force_n: NonNegative


class VehicleParams(Config):
    body: BodyParams
    tyre: TyreParams
    eawd: EawdParams
    traction_motor: MotorParams
    tv_motor: MotorParams
    inverter: InverterParams
    integrator: IntegratorParams
    driver: DriverParams
    source: str = ""


def mf_peak_x(c: float, e: float) -> float:
    """x solving x - e (x - atan x) = tan(pi / (2 c)): the Magic Formula's peak abscissa."""
    target = math.tan(math.pi / (2.0 * c))
    x = target
    for _ in range(60):  # Newton; the left side is monotonic for e < 1
        f = x - e * (x - math.atan(x)) - target
        df = 1.0 - e * (1.0 - 1.0 / (1.0 + x * x))
        step = f / df
        x -= step
        if abs(step) < 1e-14:
            break
    return x


def derive_tyre(tyre: TyreParams, body: BodyParams) -> TyreParams:
    """Fill the derived tyre constants (see module docstring)."""
    p = tyre.cornering_stiffness_peak_load_factor * tyre.nominal_load_n
    shape_f = math.sin(2.0 * math.atan(body.static_load_front_wheel_n / p))
    shape_r = math.sin(2.0 * math.atan(body.static_load_rear_wheel_n / p))
    return replace(
        tyre,
        long_peak_x=mf_peak_x(tyre.long_shape_c, tyre.long_curvature_e),
        lat_peak_x=mf_peak_x(tyre.lat_shape_c, tyre.lat_curvature_e),
        c_ky_front_n_rad=0.5 * tyre.front_axle_cornering_stiffness_n_rad / shape_f,
        c_ky_rear_n_rad=0.5 * tyre.rear_axle_cornering_stiffness_n_rad / shape_r,
    )


class MotorsFile(Config):
    traction: MotorParams
    tv: MotorParams


class VehicleFile(Config):
    """The tables of ``plant/data/vehicle.toml``."""

    body: BodyParams
    tyre: TyreParams
    eawd: EawdParams
    motor: MotorsFile
    inverter: InverterParams
    integrator: IntegratorParams
    driver: DriverParams


class ParamsError(ValueError):
    """A plant parameter file is wrong (one line with file and key path)."""


def params_from_dict(data: dict, source: str = "<dict>") -> VehicleParams:
    try:
        f = convert(data, VehicleFile, source)
    except ConfigError as exc:
        raise ParamsError(str(exc)) from None
    return VehicleParams(body=f.body, tyre=derive_tyre(f.tyre, f.body), eawd=f.eawd,
                         traction_motor=f.motor.traction, tv_motor=f.motor.tv, inverter=f.inverter,
                         integrator=f.integrator, driver=f.driver, source=source)


def load_raw(path: str | Path | None = None) -> dict:
    try:
        return read_toml(path or DATA_FILE, "vehicle parameter file")
    except ConfigError as exc:
        raise ParamsError(str(exc)) from None


@functools.lru_cache(maxsize=8)
def _load_cached(path: str) -> VehicleParams:
    return params_from_dict(load_raw(path), source=path)


def load_params(path: str | Path | None = None) -> VehicleParams:
    """The plant parameters (cached per file)."""
    return _load_cached(str(path or DATA_FILE))


def understeer_gradient_rad_s2_m(p: VehicleParams) -> float:
    """K_us of (5.7) from the plant's own parameters [rad per m/s^2]."""
    b = p.body
    L = b.wheelbase_m
    cf = p.tyre.front_axle_cornering_stiffness_n_rad
    cr = p.tyre.rear_axle_cornering_stiffness_n_rad
    return b.mass_kg / L * (b.cg_to_rear_axle_m / cf - b.cg_to_front_axle_m / cr)
