"""Run metrics from a recording, and the check of a scenario's ``[pass]`` criteria.

Metric names, units and labels: `hil_sim.metric_registry` (``compute_metrics`` returns
exactly its "run" metrics plus ``completed_reason``). docs/design.md §8's (``summary.json``): ``max_abs_beta_deg``,
``yaw_rate_mse`` (7.1), ``max_abs_lateral_deviation_m``, ``max_slip_front``,
``max_slip_rear``, ``mean_traction_force_n``, ``fx_tracking_rmse_n``,
``final_speed_kph``, ``max_abs_ay_g``, ``cones_hit``, and ``completed``; plus
extras (``max_abs_vy_m_s``, tyre slip angles, Mz figures, ``peak_fx_target_n``,
``vcu_step_p99_ms``...). A metric that does not apply to the run is ``None``.

Definitions (all from plant ground truth unless said otherwise):

- the *manoeuvre* runs from the first truth sample to the first one with
  ``done`` true (the plant reached the end of the manoeuvre), or to the last
  sample when ``done`` never became true;
- ``yaw_rate_mse`` = (1/n) sum (r_ref,k - r_k)^2 (7.1) over the VCU_Lateral
  frames inside the manoeuvre, r_ref = ``VCU_Lateral.YawRateRef`` as sent, r =
  true yaw rate linearly interpolated at each frame's delivery time [rad^2/s^2];
- ``max_slip_front``/``rear``: largest |slip ratio| of the axle's two wheels
  after the first 0.5 s (launch transients at standstill); ``*_all``: whole run;
- ``mean_traction_force_n``: mean true ``fx_total_n`` over samples with pedal > 0
  (longitudinal pedal scenarios);
- ``fx_tracking_rmse_n``: RMS of ``VCU_Long.FxTarget`` - true ``fx_total_n``
  (interpolated at the frame times) from the first pedal press to the end of the
  manoeuvre, pedal back-offs included (pedal scenarios);
- ``fx_tracking_steady_rmse_n`` (extra): the same RMS over the frames whose target has
  been settled for ``STEADY_SETTLE_S`` (every target of the second before within
  max(2 %, 20 N) of it, and at least 100 N): what the Fx tracking adjustment (4.5)
  acts on, without the pedal-step transients that the loop delay makes;
- ``max_abs_beta_deg`` counts samples with |Vx| >= 1 m/s only (side slip is
  undefined at standstill, e.g. before a launch);
- ``launch_slip_band``, ``launch_min_slip``, ``launch_traction_mu_share`` (extras): slip
  regulation of a pedal launch, see `_launch_metrics`;
- ``friction_drop_slip_recovery_s``, ``friction_drop_peak_slip``,
  ``friction_rise_traction_recovery_s`` (extras): friction steps under the front axle, see
  `_friction_step_metrics`;
- ``sine_dwell_yaw_ratio_1s``, ``sine_dwell_yaw_ratio_1_75s``,
  ``sine_dwell_lateral_displacement_m`` (extras): FMVSS 126's stability and responsiveness
  figures of a sine with dwell (open-loop steering with a reversal), see `_sine_dwell_metrics`;
- ``cones_hit``: the plant's count, on cone courses only (a path named
  ``iso3888*`` or cones in ``/bench/meta``), else None;
- ``completed``: the end of the manoeuvre was reached (``done``, or the truth
  reaches the scenario's ``duration_s``), |beta| never above 10 deg, and on a path
  never more than 2.5 m off it. ``path_end_reached`` (extra) says whether the car
  also passed the path's end (a criterion ``path_end_reached = true`` can ask for it).

Which metrics apply follows the scenario (argument, else ``/bench/meta``):
``driver.lateral.mode == "path"`` for the path metrics, ``driver.longitudinal.mode
== "pedal"`` for the traction metrics. Without any scenario they are computed
wherever the data allow (a nonzero ``lateral_deviation_m``; pedal > 0).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from hil_sim import metric_registry

G_M_S2 = 9.80665
BETA_LIMIT_DEG = 10.0          # docs/design.md §8: completed only with |beta| <= 10 deg
PATH_LIMIT_M = 2.5             # ... and never more than 2.5 m off the path
SLIP_SETTLE_S = 0.5            # slip maxima ignore the first 0.5 s
BETA_MIN_SPEED_M_S = 1.0       # side slip is undefined at standstill: ignored below this speed
CONE_PATHS = ("iso3888",)      # named paths that carry cones (plant/paths.py)
DURATION_TOL_S = 0.05          # the truth comes every 10 ms; the last sample may fall short

LAUNCH_BAND_AFTER_S = 1.5     # launch_slip_band: from this long after the first pedal press
FRICTION_STEP = 0.2            # a change of the front wheels' mu by more than this is a friction step
SLIP_RECOVERED = 0.2           # friction_drop_slip_recovery_s: every wheel back under this slip
TRACTION_RECOVERED = 0.9       # friction_rise_traction_recovery_s: traction back to this share of FxTarget

# FMVSS 126 S5.2 (sine with dwell): steering events by the steering wheel angle, the checks' times
SWD_START_DEG = 5.0            # the steering has begun once |steering wheel| reaches this ...
SWD_ZERO_DEG = 0.5             # ... from its last sample under this (BOS); COS: back under it at the end
SWD_YAW_AFTER_COS_S = (1.0, 1.75)   # yaw rate ratios at COS + these
SWD_LATERAL_AFTER_BOS_S = 1.07      # lateral displacement of the CG at BOS + this

STEADY_SETTLE_S = 1.0          # fx_tracking_steady_rmse_n: the target held this long
STEADY_REL_TOL, STEADY_ABS_TOL_N, STEADY_MIN_TARGET_N = 0.02, 20.0, 100.0


def settled_mask(t_s: np.ndarray, target: np.ndarray, settle_s: float = STEADY_SETTLE_S,
                 rel_tol: float = STEADY_REL_TOL, abs_tol: float = STEADY_ABS_TOL_N,
                 min_target: float = STEADY_MIN_TARGET_N) -> np.ndarray:
    """True where ``target`` has stayed within max(rel_tol |target|, abs_tol) of its current
    value over the ``settle_s`` before (and there is that much history), |target| >= min_target."""
    t_s = np.asarray(t_s, float)
    target = np.asarray(target, float)
    out = np.zeros(len(target), bool)
    start = 0
    for i in range(len(target)):
        while t_s[start] < t_s[i] - settle_s:
            start += 1
        if t_s[i] - t_s[0] < settle_s or abs(target[i]) < min_target:
            continue
        tol = max(rel_tol * abs(target[i]), abs_tol)
        window = target[max(start - 1, 0):i + 1]          # from the last frame at or before t - settle_s
        out[i] = bool(np.all(np.abs(window - target[i]) <= tol))
    return out


METRIC_NAMES = metric_registry.SUMMARY_METRICS      # docs/design.md §8: summary.json metrics


def _dig(obj: Any, *keys: str) -> Any:
    """``obj.a.b`` or ``obj["a"]["b"]``, None where missing."""
    for k in keys:
        if obj is None:
            return None
        if isinstance(obj, Mapping):
            obj = obj.get(k)
        else:
            obj = getattr(obj, k, None)
    return obj


@dataclass
class ScenarioInfo:
    """What the metrics need from a scenario (a ``Scenario`` dataclass or its TOML dict)."""

    name: str | None = None
    duration_s: float | None = None
    longitudinal_mode: str | None = None     # "speed" | "pedal" | None (unknown)
    lateral_mode: str | None = None          # "path" | "steer" | "none" | None (unknown)
    path_name: str | None = None             # named path of a path scenario
    controller: str | None = None
    pass_criteria: Any = None                # as check_pass takes them; None: no [pass] table

    @classmethod
    def from_any(cls, scenario: Any) -> "ScenarioInfo":
        if scenario is None:
            return cls()
        if isinstance(scenario, ScenarioInfo):
            return scenario
        dur = _dig(scenario, "duration_s")
        crit = _dig(scenario, "pass_criteria")
        if crit is None:
            crit = _dig(scenario, "pass")
        for alt in ("pass_", "criteria"):
            if crit is None:
                crit = _dig(scenario, alt)
        if crit is not None and not isinstance(crit, Mapping):
            crit = list(crit) if isinstance(crit, (list, tuple)) else None
        return cls(name=_dig(scenario, "name"),
                   duration_s=float(dur) if isinstance(dur, (int, float)) else None,
                   longitudinal_mode=_str(_dig(scenario, "driver", "longitudinal", "mode")),
                   lateral_mode=_str(_dig(scenario, "driver", "lateral", "mode")),
                   path_name=_str(_dig(scenario, "driver", "lateral", "path")),
                   controller=_str(_dig(scenario, "ecu", "controller")),
                   pass_criteria=crit)


def _str(v: Any) -> str | None:
    return None if v is None else str(getattr(v, "value", v))


def _f(x: Any) -> float | None:
    """Plain float for JSON, None for empty/NaN."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _maxabs(a: np.ndarray) -> float | None:
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.max(np.abs(a))) if a.size else None


def _col(tab, name: str) -> np.ndarray | None:
    if tab is None or name not in tab:
        return None
    a = np.asarray(tab[name], dtype=float)
    return a if np.isfinite(a).any() else None


def _interp(t_query: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    ok = np.isfinite(y)
    return np.interp(t_query, t[ok], y[ok])


def manoeuvre_window(truth) -> tuple[float, float, bool]:
    """(t_start, t_end, done_reached) of the manoeuvre in truth time."""
    t = truth.t_s
    done = truth["done"] if "done" in truth else None
    if done is not None:
        d = np.asarray(done, dtype=float)
        hit = np.flatnonzero(np.nan_to_num(d) > 0.5)
        if hit.size:
            return float(t[0]), float(t[hit[0]]), True
    return float(t[0]), float(t[-1]), False


def _has_cones(info: ScenarioInfo, rec, cones_hit: np.ndarray) -> bool:
    """Does the run have cones? /bench/meta ``cones``, else a cone course path
    (ISO 3888-1); with no scenario at all, only when some were hit."""
    if rec.meta.get("cones"):
        return True
    if info.lateral_mode is not None:
        return info.lateral_mode == "path" and bool(info.path_name) and \
            str(info.path_name).lower().startswith(CONE_PATHS)
    return bool(np.nanmax(cones_hit) > 0)


def _task_p99_ms(events: list[dict], node: str = "VCU") -> float | None:
    """Largest per-task p99 of the last ``task_stats`` event of ``node``.

    Accepted payloads: ``{"kind": "task_stats", "node": "VCU", "tasks": {name:
    {"p99_s"|"p99_ms": x, ...}}}`` or the p99 fields directly in the event."""
    best = None
    for ev in events:
        kind = ev.get("kind", ev.get("type", ev.get("event")))
        if kind != "task_stats":
            continue
        src = str(ev.get("node", ev.get("source", ev.get("process", ""))))
        if src and src.upper() != node.upper() and not src.lower().startswith(node.lower()):
            continue
        tasks = ev.get("tasks")
        entries = list(tasks.values()) if isinstance(tasks, Mapping) else (tasks if isinstance(tasks, list) else [ev])
        vals = []
        for e in entries:
            if not isinstance(e, Mapping):
                continue
            if isinstance(e.get("p99_ms"), (int, float)):
                vals.append(float(e["p99_ms"]))
            elif isinstance(e.get("p99_s"), (int, float)):
                vals.append(1000.0 * float(e["p99_s"]))
        if vals:
            best = max(vals)          # the last event wins: it covers the whole run
    return best


def _launch_metrics(truth, man: np.ndarray) -> dict:
    """Slip regulation of a pedal launch (issue 15), from the first pedal press to the last
    sample with the pedal pressed (inside the manoeuvre):

    - ``launch_slip_band``: max - min of the highest wheel slip from LAUNCH_BAND_AFTER_S after
      the press on (a limit cycle of the slip control shows as a wide band);
    - ``launch_min_slip``: the lowest slip of any wheel (a wheel driven backwards by the
      regulation, e.g. after a deep torque cut);
    - ``launch_traction_mu_share``: mean true traction / mean sum(mu_w Fz_w) of the wheels, the
      friction force the road offers (mu m g on a uniform road).
    None without a pedal press or the columns."""
    out = {"launch_slip_band": None, "launch_min_slip": None, "launch_traction_mu_share": None}
    pedal = _col(truth, "pedal_pct")
    slips = [_col(truth, f"slip_ratio_{w}") for w in ("fl", "fr", "rl", "rr")]
    if pedal is None or any(c is None for c in slips):
        return out
    t = truth.t_s
    idx = np.flatnonzero((np.nan_to_num(pedal) > 0.0) & man)
    if not idx.size:
        return out
    i0, i1 = int(idx[0]), int(idx[-1])
    win = np.zeros(len(t), bool)
    win[i0:i1 + 1] = True
    s = np.vstack(slips)
    out["launch_min_slip"] = _f(np.nanmin(s[:, win]))
    band = win & (t >= t[i0] + LAUNCH_BAND_AFTER_S)
    if band.any():
        top = np.nanmax(s[:, band], axis=0)
        out["launch_slip_band"] = _f(np.nanmax(top) - np.nanmin(top))
    fx = _col(truth, "fx_total_n")
    cols = [(_col(truth, f"mu_{w}"), _col(truth, f"fz_{w}_n")) for w in ("fl", "fr", "rl", "rr")]
    if fx is not None and all(m_ is not None and z is not None for m_, z in cols):
        offer = sum(m_ * z for m_, z in cols)
        pressed = (np.nan_to_num(pedal) > 0.0) & man
        den = float(np.nanmean(offer[pressed]))
        out["launch_traction_mu_share"] = _f(np.nanmean(fx[pressed]) / den) if den > 0 else None
    return out


def _sine_dwell_metrics(truth, applies: bool = True) -> dict:
    """FMVSS 126 S5.2 of an open-loop steering manoeuvre with a reversal (sine with dwell), from
    the true steering wheel angle, yaw rate and position:

    - BOS (beginning of steer): the last sample with |steering wheel| under ``SWD_ZERO_DEG``
      before it first reaches ``SWD_START_DEG``; COS (completion of steer): the first sample under
      ``SWD_ZERO_DEG`` after the last one at ``SWD_START_DEG`` or more;
    - ``sine_dwell_yaw_ratio_1s`` / ``_1_75s``: yaw rate at COS + 1.0 s / 1.75 s over the peak yaw
      rate of the second lobe (the largest yaw rate of the second lobe's sign between the steering
      wheel's sign change and COS; S5.2.1: <= 0.35, S5.2.2: <= 0.20);
    - ``sine_dwell_lateral_displacement_m``: the CG's lateral displacement at BOS + 1.07 s, across
      the heading at BOS (S5.2.3: >= 1.83 m for a vehicle up to 3,500 kg, amplitude >= 5 A).
    None when it does not apply (``applies``: an open-loop steering scenario), the steering has
    no reversal or the truth ends before COS + 1.75 s."""
    out = {"sine_dwell_yaw_ratio_1s": None, "sine_dwell_yaw_ratio_1_75s": None,
           "sine_dwell_lateral_displacement_m": None}
    if not applies:
        return out
    sw, yaw_rate = _col(truth, "steering_wheel_deg"), _col(truth, "yaw_rate_rad_s")
    x, y, psi = _col(truth, "x_m"), _col(truth, "y_m"), _col(truth, "yaw_rad")
    if any(c is None for c in (sw, yaw_rate, x, y, psi)):
        return out
    t = truth.t_s
    big = np.flatnonzero(np.abs(np.nan_to_num(sw)) >= SWD_START_DEG)
    if not big.size:
        return out
    first, last = int(big[0]), int(big[-1])
    small = np.abs(np.nan_to_num(sw)) < SWD_ZERO_DEG
    before = np.flatnonzero(small[:first])
    after = np.flatnonzero(small[last:])
    if not before.size or not after.size:
        return out
    i_bos, i_cos = int(before[-1]), last + int(after[0])
    sign0 = np.sign(sw[first])
    second = np.flatnonzero(np.sign(np.nan_to_num(sw[first:i_cos])) == -sign0)
    if not second.size:
        return out                                  # no reversal: not a sine with dwell
    i_rev = first + int(second[0])
    lobe = yaw_rate[i_rev:i_cos + 1] * -sign0       # the second lobe's yaw, positive
    peak = float(np.nanmax(lobe)) if lobe.size else 0.0
    t_cos = float(t[i_cos])
    if peak > 0.0 and t[-1] >= t_cos + SWD_YAW_AFTER_COS_S[-1]:
        for key, dt in zip(("sine_dwell_yaw_ratio_1s", "sine_dwell_yaw_ratio_1_75s"), SWD_YAW_AFTER_COS_S):
            out[key] = _f(float(np.interp(t_cos + dt, t, yaw_rate)) * -sign0 / peak)
    t_lat = float(t[i_bos]) + SWD_LATERAL_AFTER_BOS_S
    if t[-1] >= t_lat:
        dx = float(np.interp(t_lat, t, x)) - float(x[i_bos])
        dy = float(np.interp(t_lat, t, y)) - float(y[i_bos])
        out["sine_dwell_lateral_displacement_m"] = _f(abs(dy * math.cos(psi[i_bos]) - dx * math.sin(psi[i_bos])))
    return out


def _friction_step_metrics(truth, man: np.ndarray, long_msg) -> dict:
    """Friction steps under the front axle (issue 15), from the truth's mu of the front wheels:

    - ``friction_drop_slip_recovery_s``: from the first sample where the front wheels' lower mu
      falls by more than FRICTION_STEP to the last sample of the manoeuvre with any wheel's
      |slip| above SLIP_RECOVERED (0 when none is), i.e. back under it and staying there;
      ``friction_drop_peak_slip``: the largest |slip| from the drop on;
    - ``friction_rise_traction_recovery_s``: from the first rise by more than FRICTION_STEP to
      the first sample where the true traction reaches TRACTION_RECOVERED x ``VCU_Long.FxTarget``
      (the driver's request arbitrated against the motors' limits) at or above 300 N.
    None where the run has no such step."""
    out = {"friction_drop_slip_recovery_s": None, "friction_drop_peak_slip": None,
           "friction_rise_traction_recovery_s": None}
    mus = [_col(truth, f"mu_{w}") for w in ("fl", "fr")]
    if any(c is None for c in mus):
        return out
    t = truth.t_s
    mu_f = np.minimum(mus[0], mus[1])
    d = np.diff(mu_f)
    drops = np.flatnonzero(d < -FRICTION_STEP)
    rises = np.flatnonzero(d > FRICTION_STEP)
    slips = [_col(truth, f"slip_ratio_{w}") for w in ("fl", "fr", "rl", "rr")]
    if drops.size and all(c is not None for c in slips):
        i0 = int(drops[0]) + 1
        s = np.max(np.abs(np.vstack(slips)), axis=0)
        after = np.flatnonzero(man & (np.arange(len(t)) >= i0))
        if after.size:
            over = after[s[after] > SLIP_RECOVERED]
            out["friction_drop_slip_recovery_s"] = float(t[over[-1]] - t[i0]) if over.size else 0.0
            out["friction_drop_peak_slip"] = float(np.max(s[after]))
    fx = _col(truth, "fx_total_n")
    if rises.size and fx is not None and long_msg is not None and long_msg.n and "FxTarget" in long_msg:
        i0 = int(rises[0]) + 1
        target = _interp(t, long_msg.t_s, np.asarray(long_msg["FxTarget"], float))
        ok = np.flatnonzero(man & (np.arange(len(t)) >= i0) & (target >= 300.0)
                            & (fx >= TRACTION_RECOVERED * target))
        if ok.size:
            out["friction_rise_traction_recovery_s"] = float(t[ok[0]] - t[i0])
    return out


def compute_metrics(rec, scenario: Any = None) -> dict:
    """Metrics of one run (see the module docstring). ``scenario``: a Scenario
    object or dict; default: the scenario stored in the recording's /bench/meta."""
    info = ScenarioInfo.from_any(scenario if scenario is not None else rec.meta.get("scenario"))
    truth = rec.truth
    if truth.n == 0:
        raise ValueError(f"{rec.path}: no /plant/truth records, no metrics")
    t = truth.t_s
    t0, t_end, done_reached = manoeuvre_window(truth)
    man = t <= t_end + 1e-9
    settled = man & (t >= t0 + SLIP_SETTLE_S)
    m: dict[str, Any] = {}

    beta = _col(truth, "beta_rad")
    vx = _col(truth, "vx_m_s")
    vy = _col(truth, "vy_m_s")
    if beta is None and vx is not None and vy is not None:
        beta = np.arctan2(vy, np.maximum(np.abs(vx), 0.1))
    moving = man & (np.abs(np.nan_to_num(vx)) >= BETA_MIN_SPEED_M_S) if vx is not None else man
    b = _maxabs(beta[moving]) if beta is not None and moving.any() else None
    m["max_abs_beta_deg"] = _f(math.degrees(b)) if b is not None else None

    # lateral: does it apply?
    lat_dev = _col(truth, "lateral_deviation_m")
    if info.lateral_mode is not None:
        on_path = info.lateral_mode == "path"
    else:   # the plant writes 0.0 without a path
        on_path = lat_dev is not None and bool(np.nanmax(np.abs(lat_dev)) > 0.0)
    lateral_applies = info.lateral_mode not in ("none",)

    yaw_mse = None
    lat_msg = rec.messages.get("VCU_Lateral")
    yaw = _col(truth, "yaw_rate_rad_s")
    if lateral_applies and lat_msg is not None and lat_msg.n and yaw is not None and "YawRateRef" in lat_msg:
        tl = lat_msg.t_s
        sel = (tl >= t0) & (tl <= t_end)
        if sel.any():
            ref = np.asarray(lat_msg["YawRateRef"], float)[sel]
            err = ref - _interp(tl[sel], t, yaw)
            yaw_mse = float(np.mean(err ** 2))                      # (7.1)
    m["yaw_rate_mse"] = yaw_mse

    m["max_abs_lateral_deviation_m"] = (_f(_maxabs(lat_dev[man])) if on_path and lat_dev is not None else None)

    for axle, wheels in (("front", ("fl", "fr")), ("rear", ("rl", "rr"))):
        cols = [_col(truth, f"slip_ratio_{w}") for w in wheels]
        cols = [c for c in cols if c is not None]
        if cols:
            s = np.max(np.abs(np.vstack(cols)), axis=0)
            m[f"max_slip_{axle}"] = _f(_maxabs(s[settled])) if settled.any() else None
            m[f"max_slip_{axle}_all"] = _f(_maxabs(s))
        else:
            m[f"max_slip_{axle}"] = m[f"max_slip_{axle}_all"] = None

    pedal = _col(truth, "pedal_pct")
    fx = _col(truth, "fx_total_n")
    pedal_run = info.longitudinal_mode == "pedal" if info.longitudinal_mode is not None else pedal is not None
    pressed = (np.nan_to_num(pedal) > 0.0) & man if pedal is not None else None
    if pedal_run and fx is not None and pressed is not None and pressed.any():
        m["mean_traction_force_n"] = _f(np.nanmean(fx[pressed]))
    else:
        m["mean_traction_force_n"] = None

    long_msg = rec.messages.get("VCU_Long")
    m["fx_tracking_rmse_n"] = None
    m["fx_tracking_steady_rmse_n"] = None
    m["peak_fx_target_n"] = None
    if long_msg is not None and long_msg.n and "FxTarget" in long_msg:
        tg = long_msg.t_s
        target = np.asarray(long_msg["FxTarget"], float)
        m["peak_fx_target_n"] = _f(np.nanmax(target)) if np.isfinite(target).any() else None
        if pedal_run and fx is not None and pressed is not None and pressed.any():
            # from the first press (not the standstill before it) to the end, back-offs included
            t_press = float(t[np.flatnonzero(pressed)[0]])
            sel = (tg >= t_press) & (tg <= t_end)
            if sel.any():
                err = target[sel] - _interp(tg[sel], t, fx)
                m["fx_tracking_rmse_n"] = float(np.sqrt(np.mean(err ** 2)))
                steady = settled_mask(tg, target)[sel]
                if steady.any():
                    m["fx_tracking_steady_rmse_n"] = float(np.sqrt(np.mean(err[steady] ** 2)))

    m["final_speed_kph"] = _f(3.6 * vx[man][np.isfinite(vx[man])][-1]) if vx is not None and np.isfinite(vx[man]).any() else None

    ay = _col(truth, "ay_m_s2")
    a = _maxabs(ay[man]) if ay is not None else None
    m["max_abs_ay_g"] = _f(a / G_M_S2) if a is not None else None

    cones = _col(truth, "cones_hit")
    m["cones_hit"] = int(np.nanmax(cones)) if cones is not None and _has_cones(info, rec, cones) else None

    # extras
    m["max_abs_vy_m_s"] = _f(_maxabs(vy[man])) if vy is not None else None
    for axle in ("front", "rear"):
        a = _col(truth, f"slip_angle_{axle}_rad")
        v = _maxabs(a[man]) if a is not None else None
        m[f"max_abs_alpha_{axle}_deg"] = _f(math.degrees(v)) if v is not None else None
    m["max_abs_mz_nm"] = None
    m["mz_total_variation_per_s"] = None
    if lat_msg is not None and lat_msg.n and "MzCmd" in lat_msg:
        tl = lat_msg.t_s
        sel = (tl >= t0) & (tl <= t_end)
        mz = np.asarray(lat_msg["MzCmd"], float)[sel]
        mz = mz[np.isfinite(mz)]
        if mz.size:
            m["max_abs_mz_nm"] = float(np.max(np.abs(mz)))
            span = float(tl[sel][-1] - tl[sel][0])
            # chattering: total variation of the commanded moment per second [N m/s]
            m["mz_total_variation_per_s"] = float(np.sum(np.abs(np.diff(mz))) / span) if span > 0 else None
    m.update(_friction_step_metrics(truth, man, long_msg))
    m.update(_sine_dwell_metrics(truth, applies=info.lateral_mode in ("steer", None)))
    m.update(_launch_metrics(truth, man) if pedal_run else
             {"launch_slip_band": None, "launch_min_slip": None, "launch_traction_mu_share": None})
    m["vcu_step_p99_ms"] = _task_p99_ms(rec.events, "VCU")
    end = _col(truth, "path_end_reached")
    m["path_end_reached"] = bool((np.nan_to_num(end) > 0.5).any()) if on_path and end is not None else None

    # completed
    # simulated time: the truth runs from plant time 0 (bus time 0 on the virtual clock; on the
    # wall clock its records carry bus time, and the plant started after the bus server)
    m["sim_time_s"] = float(t[-1] - t[0])
    reached = done_reached or (info.duration_s is not None and m["sim_time_s"] >= info.duration_s - DURATION_TOL_S)
    reasons = []
    if not reached:
        reasons.append("end of manoeuvre not reached" + (
            f" (truth ends at {t[-1]:.2f} s of {info.duration_s:.2f} s)" if info.duration_s else " (no done flag)"))
    if beta is None:
        reasons.append("no side slip in the truth")
    elif m["max_abs_beta_deg"] is not None and m["max_abs_beta_deg"] > BETA_LIMIT_DEG:
        reasons.append(f"|beta| reached {m['max_abs_beta_deg']:.1f} deg > {BETA_LIMIT_DEG:g}")
    if on_path:
        dev = m["max_abs_lateral_deviation_m"]
        if dev is None:
            reasons.append("no lateral deviation in the truth on a path scenario")
        elif dev > PATH_LIMIT_M:
            reasons.append(f"{dev:.2f} m off the path > {PATH_LIMIT_M:g}")
    m["completed"] = not reasons
    m["completed_reason"] = "; ".join(reasons) if reasons else "ok"
    return m


# --------------------------------------------------------------------------- pass check

def _resolve(key: str) -> tuple[str, str]:
    """Criterion key -> (metric name, op), as `hil_sim.metric_registry.criterion` resolves it; a
    key naming no metric -> (key, "==") (its row then says "unknown metric")."""
    try:
        return metric_registry.criterion(key)
    except metric_registry.CriterionError:
        return key, "=="


def _criteria(pass_criteria: Any) -> list[tuple[str, str | None, str | None, Any]]:
    """(key, metric, op, limit) from a ``[pass]`` table ({key: limit}), from
    ``hil_sim.scenario.Criterion`` objects, or from their dicts (/bench/meta).
    metric/op None: resolved from the key."""
    if not pass_criteria:
        return []
    if isinstance(pass_criteria, Mapping):
        return [(str(k), None, None, v) for k, v in pass_criteria.items()]
    out = []
    for c in pass_criteria:
        if isinstance(c, Mapping):
            key = c.get("key", c.get("metric"))
            out.append((str(key), c.get("metric"), c.get("op"), c.get("value", c.get("limit"))))
        elif hasattr(c, "key") and hasattr(c, "value"):
            out.append((str(c.key), getattr(c, "metric", None), getattr(c, "op", None), c.value))
        else:
            k, v = c
            out.append((str(k), None, None, v))
    return out


def check_pass(metrics: Mapping, pass_criteria: Any) -> tuple[bool, list[dict]]:
    """Check ``[pass]`` criteria against ``metrics``. ``pass_criteria``: a mapping
    {key: limit} as written in the scenario's ``[pass]`` table, or the scenario's
    parsed ``Criterion`` objects (or their dicts). Returns ``(passed, rows)`` with
    one row per criterion: ``criterion, metric, op, limit, value, ok, reason``.
    A criterion on a metric that is null (does not apply) or unknown fails."""
    rows: list[dict] = []
    for key, c_metric, c_op, limit in _criteria(pass_criteria):
        name, op = _resolve(key)
        if c_metric:
            name = str(c_metric)
        if c_op in ("<=", ">=", "=="):
            op = c_op
        value = metrics.get(name)
        row = {"criterion": str(key), "metric": name, "op": op, "limit": limit, "value": value,
               "ok": False, "reason": ""}
        if name not in metrics:
            row["reason"] = f"unknown metric '{name}'"
        elif isinstance(limit, bool) or isinstance(value, bool):
            if op != "==":
                row["reason"] = f"'{key}' is a yes/no metric: write '{name} = true|false'"
            elif value is None:
                row["reason"] = f"metric '{name}' does not apply to this run (null)"
            else:
                row["ok"] = bool(value) == bool(limit)
                row["reason"] = "ok" if row["ok"] else (
                    f"{name} is {str(bool(value)).lower()}" + (
                        f": {metrics.get('completed_reason')}" if name == "completed" else ""))
        elif not isinstance(limit, (int, float)):
            row["reason"] = f"limit {limit!r} for '{key}' is not a number"
        elif value is None:
            row["reason"] = f"metric '{name}' does not apply to this run (null)"
        elif not isinstance(value, (int, float)):
            row["reason"] = f"metric '{name}' is not a number ({value!r})"
        else:
            if op == "==":
                op = row["op"] = "<="
            row["ok"] = value <= limit if op == "<=" else value >= limit
            row["reason"] = "ok" if row["ok"] else f"{name} = {value:.6g} {'>' if op == '<=' else '<'} {limit:g}"
        rows.append(row)
    return all(r["ok"] for r in rows), rows
