"""The one list of run metrics: name, unit, label, definition, which way is better, format.

Everything that names a metric reads it from here: ``summary.json`` (`hil_sim.metrics`
computes exactly the `RUN` metrics), the ``[pass]`` criteria of a scenario (`criterion`),
the console table after a bench run (`hil_sim.report_console`), ``hil-sim report``,
``hil-sim compare`` and ``tools/scenario_table.py``. Each view's selection is in `VIEWS`.
Definitions in detail: the docstring of `hil_sim.metrics`.
"""
from __future__ import annotations

from dataclasses import dataclass

LOWER, HIGHER, NEITHER = "lower", "higher", ""


@dataclass(frozen=True)
class Metric:
    name: str            # key in summary.json / report.json / compare.csv
    unit: str            # SI or display unit ("-": dimensionless; "": yes/no)
    label: str           # short human label, without the unit
    definition: str      # one sentence
    better: str = LOWER  # "lower" | "higher" | "" (no ranking)
    fmt: str = ".4g"     # format spec of a number
    kind: str = "number"  # "number" | "count" | "bool"
    source: str = "run"  # "run": hil_sim.metrics.compute_metrics; "compare": hil-sim compare;
    #                      "summary": a bench summary field

    @property
    def title(self) -> str:
        """The label with its unit, for a column or row header."""
        return f"{self.label} [{self.unit}]" if self.unit and self.unit != "-" else self.label

    def format(self, value) -> str:
        """A value as the tables show it: '-' for null, yes/no for booleans."""
        if value is None:
            return "-"
        if isinstance(value, bool):
            return "yes" if value else "no"
        if isinstance(value, (int, float)):
            try:
                return format(value, self.fmt)
            except (ValueError, TypeError):
                return str(value)
        return str(value)


_M = Metric
METRICS: tuple[Metric, ...] = (
    # docs/design.md §8: summary.json metrics
    _M("max_abs_beta_deg", "deg", "max |beta|",
       "largest |body side slip angle| inside the manoeuvre, samples with |Vx| >= 1 m/s", fmt=".3f"),
    _M("yaw_rate_mse", "(rad/s)^2", "yaw-rate MSE",
       "(7.1): mean of (VCU_Lateral.YawRateRef - true yaw rate)^2 over the VCU_Lateral frames of the manoeuvre",
       fmt=".3g"),
    _M("max_abs_lateral_deviation_m", "m", "max path deviation",
       "largest |lateral distance to the path| inside the manoeuvre (path scenarios)", fmt=".3f"),
    _M("max_slip_front", "-", "max slip front (t > 0.5 s)",
       "largest |slip ratio| of the front wheels after the first 0.5 s", fmt=".3f"),
    _M("max_slip_rear", "-", "max slip rear (t > 0.5 s)",
       "largest |slip ratio| of the rear wheels after the first 0.5 s", fmt=".3f"),
    _M("mean_traction_force_n", "N", "mean traction force",
       "mean true total traction force while the pedal is pressed (pedal scenarios)", HIGHER, ".0f"),
    _M("fx_tracking_rmse_n", "N", "Fx tracking RMSE",
       "RMS of VCU_Long.FxTarget - true total traction force from the first pedal press (pedal scenarios)",
       fmt=".0f"),
    _M("final_speed_kph", "km/h", "final speed", "true speed at the end of the manoeuvre", HIGHER, ".2f"),
    _M("max_abs_ay_g", "g", "max |Ay|", "largest |lateral acceleration| inside the manoeuvre", fmt=".3f"),
    _M("cones_hit", "-", "cones hit", "cones the car touched (cone courses only)", fmt="d", kind="count"),
    _M("completed", "", "completed",
       "end of the manoeuvre reached, |beta| never above 10 deg and never more than 2.5 m off a path",
       HIGHER, kind="bool"),
    # extras
    _M("path_end_reached", "", "path end reached", "the car passed the end of its path (path scenarios)",
       HIGHER, kind="bool"),
    _M("fx_tracking_steady_rmse_n", "N", "Fx tracking RMSE, settled target",
       "the Fx tracking RMS over the frames whose target has been settled for 1 s", fmt=".0f"),
    _M("friction_drop_slip_recovery_s", "s", "slip recovery after a friction drop",
       "from the front wheels' mu falling by > 0.2 to the last sample with any wheel's |slip| > 0.2", fmt=".3f"),
    _M("friction_drop_peak_slip", "-", "peak slip after a friction drop",
       "largest |slip| of any wheel from the friction drop on", fmt=".3f"),
    _M("friction_rise_traction_recovery_s", "s", "traction recovery after a friction rise",
       "from the front wheels' mu rising by > 0.2 to the true traction reaching 90 % of VCU_Long.FxTarget",
       fmt=".3f"),
    _M("launch_slip_band", "-", "launch slip band",
       "max - min of the highest wheel slip from 1.5 s after the first pedal press to the release", fmt=".3f"),
    _M("launch_min_slip", "-", "lowest launch slip",
       "lowest slip of any wheel from the first pedal press to the release", HIGHER, ".3f"),
    _M("launch_traction_mu_share", "-", "launch traction / mu m g",
       "mean true traction / mean sum(mu Fz) of the wheels while the pedal is pressed", HIGHER, ".3f"),
    _M("sine_dwell_yaw_ratio_1s", "-", "yaw rate at COS + 1 s / peak",
       "FMVSS 126 S5.2.1: yaw rate 1.0 s after the completion of steer over the second lobe's peak yaw rate",
       fmt=".3f"),
    _M("sine_dwell_yaw_ratio_1_75s", "-", "yaw rate at COS + 1.75 s / peak",
       "FMVSS 126 S5.2.2: yaw rate 1.75 s after the completion of steer over the second lobe's peak yaw rate",
       fmt=".3f"),
    _M("sine_dwell_lateral_displacement_m", "m", "lateral displacement at BOS + 1.07 s",
       "FMVSS 126 S5.2.3: the CG's displacement across the initial heading 1.07 s after the beginning of steer",
       HIGHER, ".3f"),
    _M("max_abs_vy_m_s", "m/s", "max |Vy|", "largest |lateral speed| inside the manoeuvre", fmt=".3f"),
    _M("max_abs_alpha_front_deg", "deg", "max |alpha front|", "largest |front tyre slip angle|", fmt=".2f"),
    _M("max_abs_alpha_rear_deg", "deg", "max |alpha rear|", "largest |rear tyre slip angle|", fmt=".2f"),
    _M("max_abs_mz_nm", "N m", "max |Mz|", "largest |commanded yaw moment| (VCU_Lateral.MzCmd)", fmt=".0f"),
    _M("mz_total_variation_per_s", "N m/s", "Mz chattering",
       "total variation per second of the commanded yaw moment inside the manoeuvre", fmt=".0f"),
    _M("peak_fx_target_n", "N", "peak Fx target", "largest VCU_Long.FxTarget", NEITHER, ".0f"),
    _M("max_slip_front_all", "-", "max slip front (whole run)", "largest |slip ratio| of the front wheels",
       fmt=".3f"),
    _M("max_slip_rear_all", "-", "max slip rear (whole run)", "largest |slip ratio| of the rear wheels",
       fmt=".3f"),
    _M("vcu_step_p99_ms", "ms", "VCU step p99", "99th percentile of the VCU task execution time (wall time)",
       fmt=".3f"),
    _M("sim_time_s", "s", "simulated time", "bus time of the last truth sample", NEITHER, ".2f"),
    # hil-sim compare, from the recording
    _M("mz_saturation_share", "share", "Mz at bound",
       "share of VCU_Lateral frames with |MzCmd| at the (6.17) bound", fmt=".3g", source="compare"),
    _M("tv_torque_total_variation_per_s", "N m/s", "TV-motor torque chattering",
       "total variation per second of both axles' TV motor torque commands", fmt=".0f", source="compare"),
    # bench summary fields shown beside the metrics
    _M("realtime_factor", "x", "RTF", "simulated time / wall time of the simulation", HIGHER, ".3g",
       source="summary"),
    _M("passed", "", "pass", "every [pass] criterion holds", HIGHER, kind="bool", source="summary"),
)

BY_NAME: dict[str, Metric] = {m.name: m for m in METRICS}
RUN: tuple[str, ...] = tuple(m.name for m in METRICS if m.source == "run")
SUMMARY_METRICS: tuple[str, ...] = RUN[:RUN.index("completed")]      # docs/design.md §8's ten
BOOL_METRICS: tuple[str, ...] = tuple(m.name for m in METRICS if m.source == "run" and m.kind == "bool")
NUMERIC_METRICS: tuple[str, ...] = tuple(n for n in RUN if n not in BOOL_METRICS)

# which metrics each table shows, in its order
VIEWS: dict[str, tuple[str, ...]] = {
    "console": ("max_abs_beta_deg", "yaw_rate_mse", "max_abs_lateral_deviation_m", "max_slip_front",
                "max_slip_rear", "mean_traction_force_n", "fx_tracking_rmse_n", "fx_tracking_steady_rmse_n",
                "final_speed_kph", "max_abs_ay_g", "cones_hit", "vcu_step_p99_ms"),
    "report": RUN,
    "compare": ("yaw_rate_mse", "max_abs_beta_deg", "max_abs_ay_g", "max_abs_vy_m_s",
                "max_abs_lateral_deviation_m", "completed", "max_abs_mz_nm", "mz_saturation_share",
                "mz_total_variation_per_s", "tv_torque_total_variation_per_s", "vcu_step_p99_ms"),
    "compare_ranked": ("yaw_rate_mse", "max_abs_beta_deg", "max_abs_ay_g", "max_abs_vy_m_s",
                       "mz_total_variation_per_s"),
    "scenario_table": ("passed", "max_slip_front", "max_slip_rear", "mean_traction_force_n", "fx_tracking_rmse_n",
                       "fx_tracking_steady_rmse_n", "final_speed_kph", "max_abs_beta_deg", "yaw_rate_mse",
                       "max_abs_lateral_deviation_m", "max_abs_ay_g", "cones_hit", "completed",
                       "realtime_factor"),
}


def view(name: str) -> tuple[Metric, ...]:
    """The metrics of table ``name`` (a key of `VIEWS`), in order."""
    return tuple(BY_NAME[n] for n in VIEWS[name])


def fmt_value(name: str, value) -> str:
    """``value`` of metric ``name`` as the tables show it (generic 4 digits for other keys)."""
    m = BY_NAME.get(name)
    return m.format(value) if m is not None else Metric(name, "", name, "").format(value)


class CriterionError(ValueError):
    """A [pass] key that names no metric (the message lists the valid names)."""


def criterion(key: str) -> tuple[str, str]:
    """A ``[pass]`` key -> (metric, op): ``max_X`` -> X <= v and ``min_X`` -> X >= v when X is a
    metric, else the key itself is the metric (``max_abs_beta_deg``: an upper bound, as is any
    bare numeric metric); a yes/no metric (completed, path_end_reached) -> "==".
    `CriterionError` for a key naming no metric."""
    if key in BOOL_METRICS:
        return key, "=="
    for prefix, op in (("min_", ">="), ("max_", "<=")):
        if key.startswith(prefix) and key[len(prefix):] in NUMERIC_METRICS:
            return key[len(prefix):], op
    if key in NUMERIC_METRICS:
        return key, ">=" if key.startswith("min_") else "<="
    raise CriterionError(
        f"max_<metric>, min_<metric>, a metric name or {' / '.join(BOOL_METRICS)}, with a metric among "
        + ", ".join(NUMERIC_METRICS))
