"""ECU calibration: vehicle model parameters and control calibrations from TOML.

`load_calibration(path=None) -> Calibration` reads ``ecu/data/calibration.toml``
(or ``path``) with the typed-config layer (`hil_sim.core.config`). Each TOML table
``[name]`` becomes the frozen struct held in the `Calibration` field of the same
name; unknown sections or keys, missing keys, wrong types, NaN/inf and values out
of a field's range raise `CalibrationError` with one line naming file and key path.

``[vehicle]`` is the ECUs' one copy of the vehicle (`VehicleCal`): the VCU's
longitudinal chain, its lateral chain (`ecu.control.lateral.calibration`) and the
MCUs all read it; it may deliberately differ from the plant's ``plant/data/vehicle.toml``.

Adding a section (e.g. ``[lateral]``):

1. define ``class LateralCal(Config): ...`` (fields with SI unit suffixes, ranges as
   ``Positive``/``NonNegative``/``Fraction`` or ``Annotated[float, Range(...)]``; give a
   field a default only if the file may omit it),
2. add a field ``lateral: LateralCal | None = None`` to `Calibration` (the ``None``
   default keeps older files loadable; without a default the section is mandatory),
3. add the ``[lateral]`` table, with a source comment beside each value, to
   ``ecu/data/calibration.toml``.
"""
from __future__ import annotations

from pathlib import Path

from hil_sim.core.config import (ConfigError, Config, Count, Fraction, NonNegative, Positive, convert,
                                 invalid, read_toml, replace)

DATA_DIR = Path(__file__).resolve().parent.parent / "data"
DEFAULT_PATH = DATA_DIR / "calibration.toml"


class CalibrationError(ValueError):
    """A calibration file does not match the `Calibration` schema (one line)."""


class VehicleCal(Config):
    mass_kg: Positive
    cg_to_front_axle_m: Positive
    cg_to_rear_axle_m: Positive
    cornering_stiffness_front_n_rad: Positive
    cornering_stiffness_rear_n_rad: Positive
    yaw_inertia_kg_m2: Positive
    track_m: Positive
    cg_height_m: Positive
    wheel_radius_m: Positive
    gravity_m_s2: Positive
    tyre_long_stiffness_n: Positive
    steering_ratio: Positive                   # steering-wheel angle per front wheel angle
    tv_wheel_torque_max_nm: Positive           # vectoring torque capacity at each wheel

    @property
    def understeer_gradient_rad_s2_m(self) -> float:
        """K_us (5.7) in rad/(m/s^2): m/(a+b) (b/Cf - a/Cr)."""
        a, b = self.cg_to_front_axle_m, self.cg_to_rear_axle_m
        return self.mass_kg / (a + b) * (b / self.cornering_stiffness_front_n_rad
                                         - a / self.cornering_stiffness_rear_n_rad)

    @property
    def tv_force_max_n(self) -> float:
        """|F_TV| per axle: the wheel torque shifted to one wheel and taken from the other,
        F_TV = F_xL - F_xR = 2 * T_TV,wheel / r_w (about 3636 N)."""
        return 2.0 * self.tv_wheel_torque_max_nm / self.wheel_radius_m

    @property
    def wheelbase_m(self) -> float:
        return self.cg_to_front_axle_m + self.cg_to_rear_axle_m


class DrivetrainCal(Config):
    planetary_rho: Positive
    tv_gear_ratio: Positive
    tv_kinematic_sign: float
    trac_motor_inertia_kg_m2: Positive
    tv_motor_inertia_kg_m2: Positive
    wheel_inertia_kg_m2: Positive
    half_shaft_stiffness_nm_rad: Positive
    half_shaft_damping_nm_s_rad: NonNegative

    @property
    def sun_to_carrier(self) -> float:
        """rho / (1 + rho) (2.1), (4.16)-(4.18): carrier speed per motor speed."""
        return self.planetary_rho / (1.0 + self.planetary_rho)


class MotorLimitsCal(Config):
    trac_max_torque_nm: Positive
    trac_max_power_w: Positive
    trac_rate_limit_nm_s: Positive
    trac_time_constant_s: Positive
    tv_max_torque_nm: Positive
    tv_max_power_w: Positive
    tv_rate_limit_nm_s: Positive
    tv_time_constant_s: Positive


class TasksCal(Config):
    vcu_period_s: Positive
    mcu_period_s: Positive


class PedalCal(Config):
    max_force_n: NonNegative
    zero_pedal_force_n: NonNegative
    target_rate_limit_n_s: NonNegative
    invalid_ramp_n_s: NonNegative


class WeightsCal(Config):
    q: NonNegative
    r: NonNegative


class SplitCal(Config):
    table: str
    fallback_front_share: Fraction


class FxAdjustCal(Config):
    table: str
    factor_min: Positive
    factor_max: Positive
    min_target_n: float
    freeze_when_slip_limited: bool
    reference_time_constant_s: float = 0.0   # reference model of the axle response (0: none)


class SlipCal(Config):
    table: str
    target: Fraction
    factor_min: Fraction
    proportional_gain: float
    floor_speed_m_s: Positive
    definition: str
    prediction_time_s: float = 0.0        # loop-delay compensation of the slip (0: none)
    slip_rate_filter_s: float = 0.0       # low-pass of the slip rate
    feedforward_margin: float = 0.0       # allowed force <= margin * carried force while over target (0: off)
    road_force_filter_s: float = 0.0      # low-pass of the carried-force estimate
    min_demand_n: float = 300.0           # below this axle demand the limiter disengages
    capacity_floor: float = 0.0           # allowed force >= this * estimated road capacity
    capacity_decay_s: float = 0.3         # capacity memory decays towards the carried force while slipping
    fast_recovery_1_s: float = 0.0        # recovery rate (per capacity) below fast_recovery_share * capacity
    fast_recovery_share: float = 0.0
    launch_lead_n: float = 0.0            # lead of an axle request over its carried force at standstill (0: off)
    launch_rate_speed_m_s: float = 0.0    # the lead grows to unlimited at this speed
    # slip target from the friction estimate (ecu.control.friction): s* = share * 3 mu Fz / C_x
    # (brush-model peak) = share * 1.5 capacity / C_x, clamped; 0: the fixed ``target``
    target_peak_share: float = 0.0
    target_min: float = 0.01
    target_max: float = 0.2
    relative_error: bool = False          # fuzzy input (s_p - s*) / s* instead of s_p - s*
    feedforward_error: float = 0.0        # the feed-forward cut acts above this error
    feedforward_raw: bool = False         # the cut's reference is also the unfiltered carried force
    spin_down_time_s: float = 0.0         # spin-down term of the cut (0: off)
    preview: bool = False                 # front-to-rear friction preview (ecu.vcu.control)
    preview_rise: bool = False            # ... and of a friction rise (the front's grip, ecu.vcu.control)
    preview_rise_ratio: float = 1.3       # ... once the front's mu estimate exceeds the rear's by this factor
    preview_rise_hold_s: float = 0.0      # ... then the rear's grip ramp runs this long unless it slides (0: off)
    preview_lead_s: float = 0.0           # ... applied this much earlier than one wheelbase / Vx
    grip_error: float = -1e9              # under this error for grip_time_s: more grip than known,
    grip_time_s: float = 0.0              # the limiter raises the allowed force fast (0: off)
    grip_exit_error: float | None = None  # ... and goes on while under this error (None: grip_error)
    grip_rate_1_s: float = 0.0            # ... at this rate per capacity
    grip_pause_s: float = 0.0             # ... pausing at most this long near the exit error (0: ends there)
    grip_walking_measured: bool = False   # ... at walking pace (wheels alike) on the measured slip, not the predicted one
    # walking pace: the engaged limiter holds the wheels' speed (SlipLimiter._launch_regulation_n)
    launch_regulation_speed_m_s: NonNegative = 0.0   # below this Vx (0: off)
    launch_regulation_time_s: Positive = 0.025       # time constant of the wheel-speed error
    launch_regulation_filter_s: NonNegative = 0.0    # first-order lag on the regulation's allowed force (0: none)
    launch_regulation_alike_share: Fraction = 0.5    # ... while the lower wheel slip is >= this x the higher
    launch_regulation_alike_width: NonNegative | None = None  # ... or the two slips within this of each other (None: off)
    launch_regulation_noise_sigmas: NonNegative = 0.0  # ... or, with the noise seen, within share x this x its noise
    launch_regulation_noise_shift_n: NonNegative = 0.0  # ... and the TV shift within share x this
    # the axle slip the engaged limiter regulates, with the noise seen: the two wheels' mean while their
    # difference is within share x this x its noise std (ecu.vcu.control._axle_slip; 0: the higher wheel's)
    axle_slip_noise_sigmas: NonNegative = 0.0
    engage_min_road_n: NonNegative = 0.0  # engage only while the axle's tyres carry at least this (COO, filtered)
    # walking pace with the wheel-speed noise seen (ecu.control.sensor_noise.SeenNoise on each axle's
    # wheel-speed difference, ecu.vcu.control; 0 on a noise-free sensor): engage only while the tyres
    # carry engage_min_road_n + the share seen x engage_noise_road_n
    engage_noise_road_n: NonNegative = 0.0
    noise_filter_s: NonNegative = 1.0        # the seen noise: low-pass of the second differences' products
    noise_floor_share: NonNegative = 0.5     # ... none under this x the sensor model's std ([wheel_speed_sensor])
    noise_full_share: NonNegative = 0.7      # ... all from this x it
    noise_hold_s: NonNegative = 0.0          # ... held, decaying by the model's std in this time (0: not held)


class CooFxCal(Config):
    q: NonNegative
    r: NonNegative
    substeps: Count


class CooVxCal(Config):
    q: NonNegative
    r: NonNegative
    standstill_wheel_speed_rad_s: NonNegative
    standstill_pedal_pct: NonNegative
    wheel_correction_gain_1_s: NonNegative
    wheel_correction_max_slip: NonNegative
    coast_force_n: NonNegative
    # recovery after a stall (a measured VCU step gap over stall_gap_s; 0: off), CooVx._stall_recovery
    stall_gap_s: NonNegative = 0.0
    stall_recovery_s: NonNegative = 1.0
    stall_recovery_gain_1_s: NonNegative = 5.0
    stall_accel_margin_m_s2: NonNegative = 0.5
    stall_integrate_max_s: NonNegative = 0.5


class McuTracCal(Config):
    linearisation_speed_kph: NonNegative
    q: NonNegative
    r: NonNegative
    reference_time_constant_s: NonNegative
    substeps: Count
    reference_time_constant_decrease_s: float = -1.0   # < 0: as reference_time_constant_s


class McuTvCal(Config):
    linearisation_speed_kph: NonNegative
    linearisation_ay_g: NonNegative
    cornering_stiffness_scale: NonNegative
    q: NonNegative
    r: NonNegative
    reference_time_constant_s: NonNegative
    substeps: Count
    # With the wheel-speed noise seen (ecu.control.sensor_noise.SeenNoise on each wheel) and no F_TV
    # asked, this share of the (5.39) command is not given (the TV motor idles: an open differential),
    # fading out as |F_TV reference| reaches [tv_lsd] engage_n (0: off)
    idle_share: Fraction = 0.0
    noise_filter_s: NonNegative = 1.0       # the seen noise (SeenNoise): low-pass of the second differences' products
    noise_floor_share: NonNegative = 0.5    # ... none under this x the sensor model's std ([wheel_speed_sensor])
    noise_full_share: NonNegative = 0.7     # ... all from this x it
    noise_hold_s: NonNegative = 0.0         # ... not held (SeenNoise hold_s)


class McuObserverCal(Config):
    speed_meas_std_rad_s: Positive
    speed_process_std_rad_s2: Positive
    twist_process_std_rad_s: Positive
    force_process_std_n_s: Positive


class McuCal(Config):
    trac_ramp_down_nm_s: Positive
    tv_ramp_down_nm_s: Positive
    speed_hold_kp_n_s_m: Positive
    speed_hold_ki_n_m: Positive
    speed_hold_force_limit_n: Positive
    wheel_speed_period_s: Positive
    trac_speed_period_s: Positive
    tv_speed_period_s: Positive


class VcuCal(Config):
    axle_handover_time_s: NonNegative
    max_step_gap_s: Positive = 0.12       # the Vx estimate integrates over at most this since the last step


class PlausibilityCal(Config):
    """Sensor plausibility of the VCU (ecu/vcu/plausibility.py)."""

    min_speed_m_s: Positive
    beta_leak_time_s: Positive
    beta_kin_limit_rad: Positive
    stuck_window_s: Positive
    stuck_band_steps: Positive
    stuck_yaw_motion_rad_s: Positive
    stuck_ay_motion_m_s2: Positive
    stuck_steering_motion_rad: Positive
    steering_stuck_window_s: Positive
    steering_stuck_motion_rad_s: Positive
    rough_samples: Count
    rough_count: Count
    rough_yaw_rate_rad_s: Positive
    rough_ay_m_s2: Positive
    rough_steering_rad: Positive
    rough_pedal_pct: Positive
    rough_wheel_rad_s: Positive
    wheel_min_rad_s: NonNegative
    wheel_stuck_window_s: Positive
    wheel_stuck_band_steps: Positive
    wheel_stuck_motion_rad_s: Positive
    wheel_low_margin_rad_s: Positive
    wheel_low_time_s: NonNegative
    wheel_low_tv_max_nm: Positive
    ay_excess_m_s2: Positive
    ay_excess_window_s: Positive
    straight_window_s: Positive
    straight_yaw_rate_rad_s: Positive
    straight_steering_rad: Positive
    straight_ay_limit_m_s2: Positive
    yaw_step_rad_s: Positive = 0.15
    yaw_step_hold_s: Positive = 0.05
    yaw_step_hold_share: Fraction = 0.5


class WheelSpeedSensorCal(Config):
    """The VCU's model of the ESC wheel-speed sensors (ecu.control.sensor_noise)."""
    noise_std_rad_s: NonNegative          # white measurement noise, standard deviation
    resolution_rad_s: NonNegative         # quantisation step of the signal (DBC)


TV_LSD_ENGAGE_N = 100.0   # [tv_lsd] engage_n's default (also the TV motor's idle fade without a limited slip)


class TvLsdCal(Config):
    """Per-wheel slip control through the TV motor (ecu.control.tv_limited_slip)."""
    enable: bool
    table: str
    rate_scale_n: Positive                # the fuzzy rate [1/s] times this is the shift rate [N/s]
    authority_share: Fraction             # the axle limiter uses the gripping wheel up to this share of F_TV max
    release_time_s: Positive              # off: the shift ramps out at F_TV max per this time
    ay_filter_s: NonNegative = 0.0        # low-pass of Vx r for that
    max_ay_m_s2: Positive = 1e9           # cornering (|Ay| above this): the TV motor is the yaw controller's
    proportional_n: NonNegative = 0.0     # P action [N per unit relative error] on the error over the dead band
    error_max: Positive = 4.0             # ... clamped to this error
    prediction_time_s: NonNegative = 0.0  # d_p = d + T_p dd/dt (loop-delay compensation)
    rate_filter_s: NonNegative = 0.02     # low-pass of dd/dt
    engage_n: Positive = TV_LSD_ENGAGE_N  # the axle limiter moves to the gripping wheel as the shift grows to this
    spin_error: Positive = 1.5            # over this relative error (to 2x) the axle limiter takes the slipping wheel back
    lateral_opposing_share: Fraction = 1.0   # the lateral chain's F_TV against the shift counts this much
    lateral_priority_speed_m_s: NonNegative = 1e9   # ... up to this speed, then rising to 1 over
    lateral_priority_ramp_m_s: Positive = 10.0      # ... this speed range
    low_speed_m_s: NonNegative = 0.0      # walking pace (below): the shift bounded, held, never reversed (0: off)
    axle_force_share: Fraction = 1.0      # ... |F_TV shift| <= this x the axle force there
    braked_slip_share: NonNegative = 0.5  # ... turned (wrong way) only with the braked wheel's slip >= -this x s* ...
    wrong_way_time_s: NonNegative = 0.1   # ... and the favoured wheel spinning past it by s* this long on end
    request_feedforward: NonNegative = 0.0   # at speed: this share of each change of the axle request goes to the shift (0: off)
    feedforward_release_error: NonNegative = 0.5   # ... while the relative error is over -this (not returning to 0)
    proportional_speed_m_s: NonNegative = 0.0   # the P action's width is at least s* x this / Vx (0: s*)
    noise_sigmas: NonNegative = 0.0       # the slip-difference width is at least this x the noise of d_p (m/s) over max(Vx, floor)


class Calibration(Config):
    """One field per TOML section; see the module docstring to add one."""

    vehicle: VehicleCal
    drivetrain: DrivetrainCal
    motor_limits: MotorLimitsCal
    tasks: TasksCal
    pedal: PedalCal
    long_wosa: WeightsCal
    split: SplitCal
    fx_adjust: FxAdjustCal
    slip: SlipCal
    coo_fx: CooFxCal
    coo_vx: CooVxCal
    mcu_trac: McuTracCal
    mcu_tv: McuTvCal
    mcu_observer: McuObserverCal
    mcu: McuCal
    vcu: VcuCal
    plausibility: PlausibilityCal | None = None
    tv_lsd: TvLsdCal | None = None
    wheel_speed_sensor: WheelSpeedSensorCal | None = None
    source: str = ""              # file the calibration came from (not a section)

    def __post_init__(self):
        if self.fx_adjust.factor_min > self.fx_adjust.factor_max:
            raise invalid("fx_adjust.factor_max", f"a number >= factor_min = {self.fx_adjust.factor_min:g}",
                          self.fx_adjust.factor_max)


def load_calibration(path: str | Path | None = None) -> Calibration:
    """Read and validate a calibration file (default ``ecu/data/calibration.toml``)."""
    p = Path(path) if path is not None else DEFAULT_PATH
    try:
        data = read_toml(p, "calibration file")
        if "source" in data:
            raise ConfigError(f"{p}: source: expected a section table, got a key that is not a section")
        cal = convert(data, Calibration, str(p))
    except ConfigError as exc:
        raise CalibrationError(str(exc)) from None
    return replace(cal, source=str(p))
