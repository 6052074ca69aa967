"""Scenario files: TOML -> a validated, frozen `Scenario` dataclass tree.

`load_scenario(name_or_path)`: a path to a .toml file, or a name resolved in
`hil_sim.core.dbc.scenarios_dir()` ("dlc-low-mu" -> scenarios/dlc-low-mu.toml).
Every error is a `ScenarioError` with ONE line: `<file>: <key>: expected <what>, got <what>`.

Keys (DESIGN.md "Scenarios"):

    name = "dlc-low-mu"            # str, required
    description = "..."            # str, optional (one line, shown by `hil-sim scenarios`)
    duration_s = 12.0              # number > 0, required
    seed = 1                       # int >= 0, default 0
    [initial]  speed_kph = 120.0   # >= 0, default 0
    [road]     mu = 0.5            # in (0, 1.5], default 1.0
    [[road.zone]] x_min = .. x_max = .. y_min = .. y_max = .. mu = ..   # optional patches [m]
    [driver.longitudinal] mode = "speed" (speed_kph) | "pedal" (points = [[t_s, pedal_pct], ...])
    [driver.lateral] mode = "path" (path = NAME | points = [[x_m, y_m], ...], preview_time_s)
                          | "steer" (points = [[t_s, steering_wheel_deg], ...]) | "none"
    [ecu] controller = "wosa"|"nlmpc"|"flc"|"smc"|"off", yaw_ref_limit, slip_control,
          fx_adjust, tv_enable (bools, default true), mz_ftv_surface = "linear" | a named surface
    [sensors] noise = false, bias = false
    [pass] max_<metric> = v (metric <= v), min_<metric> = v (metric >= v), completed = true,
           path_end_reached = true; a key that is itself a metric (max_abs_beta_deg = 3,
           yaw_rate_mse = 0.01) is an upper bound (the resolution of hil_sim/metrics.py).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from plant.model.road import Zone  # a friction patch [[road.zone]], as the plant models it

CONTROLLERS = ("wosa", "nlmpc", "flc", "smc", "off")
PATHS = ("straight", "dlc-120", "iso3888-1")
METRICS = ("max_abs_beta_deg", "yaw_rate_mse", "max_abs_lateral_deviation_m", "max_slip_front",
           "max_slip_rear", "mean_traction_force_n", "fx_tracking_rmse_n", "final_speed_kph",
           "max_abs_ay_g", "cones_hit")
# extras hil_sim/metrics.py computes as well (criteria may use them)
EXTRA_METRICS = ("max_slip_front_all", "max_slip_rear_all", "max_abs_vy_m_s", "max_abs_alpha_front_deg",
                 "max_abs_alpha_rear_deg", "max_abs_mz_nm", "mz_total_variation_per_s", "peak_fx_target_n",
                 "fx_tracking_steady_rmse_n",
                 "vcu_step_p99_ms", "sim_time_s")
BOOL_METRICS = ("completed", "path_end_reached")
MU_MAX = 1.5


class ScenarioError(ValueError):
    """A scenario file is wrong; the message is one line naming file, key and expectation."""


@dataclass(frozen=True)
class RoadSpec:
    mu: float = 1.0
    zones: tuple[Zone, ...] = ()


@dataclass(frozen=True)
class InitialSpec:
    speed_kph: float = 0.0


@dataclass(frozen=True)
class LongitudinalSpec:
    mode: str = "pedal"                        # "speed" | "pedal"
    speed_kph: float | None = None
    points: tuple[tuple[float, float], ...] = ()   # (t_s, pedal_pct)


@dataclass(frozen=True)
class LateralSpec:
    mode: str = "none"                         # "path" | "steer" | "none"
    path: str | None = None
    points: tuple[tuple[float, float], ...] = ()   # path: (x_m, y_m); steer: (t_s, deg)
    preview_time_s: float | None = None


@dataclass(frozen=True)
class DriverSpec:
    longitudinal: LongitudinalSpec = field(default_factory=LongitudinalSpec)
    lateral: LateralSpec = field(default_factory=LateralSpec)


@dataclass(frozen=True)
class EcuSpec:
    controller: str = "wosa"
    yaw_ref_limit: bool = True
    slip_control: bool = True
    fx_adjust: bool = True
    tv_enable: bool = True
    mz_ftv_surface: str = "linear"


@dataclass(frozen=True)
class SensorSpec:
    noise: bool = False
    bias: bool = False


@dataclass(frozen=True)
class Criterion:
    key: str            # as written in [pass]
    metric: str         # metric name (or "completed")
    op: str             # "<=", ">=", "=="
    value: float | bool

    def check(self, metrics: dict) -> bool | None:
        """True/False, or None when the metric is missing or null (not applicable)."""
        v = metrics.get(self.metric)
        if v is None:
            return None
        if self.op == "<=":
            return v <= self.value
        if self.op == ">=":
            return v >= self.value
        return bool(v) == bool(self.value)


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float
    seed: int = 0
    description: str = ""
    initial: InitialSpec = field(default_factory=InitialSpec)
    road: RoadSpec = field(default_factory=RoadSpec)
    driver: DriverSpec = field(default_factory=DriverSpec)
    ecu: EcuSpec = field(default_factory=EcuSpec)
    sensors: SensorSpec = field(default_factory=SensorSpec)
    pass_criteria: tuple[Criterion, ...] = ()
    source: str = ""

    def to_dict(self) -> dict:
        """Plain dict (for /bench/meta and summary.json)."""
        from dataclasses import asdict
        return asdict(self)


# --------------------------------------------------------------------------- validation


class _V:
    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, expected: str, got) -> None:
        raise ScenarioError(f"{self.source}: {key}: expected {expected}, got {_show(got)}")

    def table(self, data: dict, key: str, allowed: tuple[str, ...]) -> dict:
        if not isinstance(data, dict):
            self.fail(key, "a table", data)
        for k in data:
            if k not in allowed:
                where = f"{key}.{k}" if key else k
                self.fail(where, f"one of the keys {', '.join(allowed)} (unknown key)", k)
        return data

    def number(self, value, key: str, lo=None, hi=None, lo_open=False, what=None) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(key, what or "a number", value)
        v = float(value)
        if lo is not None and (v < lo or (lo_open and v == lo)):
            self.fail(key, what or (f"a number > {lo}" if lo_open else f"a number >= {lo}"), value)
        if hi is not None and v > hi:
            self.fail(key, what or f"a number <= {hi}", value)
        return v

    def integer(self, value, key: str, lo=None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, "an integer", value)
        if lo is not None and value < lo:
            self.fail(key, f"an integer >= {lo}", value)
        return int(value)

    def boolean(self, value, key: str) -> bool:
        if not isinstance(value, bool):
            self.fail(key, "true or false", value)
        return value

    def string(self, value, key: str, choices=None) -> str:
        if not isinstance(value, str) or not value:
            self.fail(key, "a non-empty string" if not choices else " | ".join(f'"{c}"' for c in choices), value)
        if choices and value not in choices:
            self.fail(key, " | ".join(f'"{c}"' for c in choices), value)
        return value

    def mu(self, value, key: str) -> float:
        return self.number(value, key, what=f"a friction coefficient in (0, {MU_MAX}]", lo=0.0, hi=MU_MAX,
                           lo_open=True)

    def points(self, value, key: str, what: str, sorted_first: bool) -> tuple:
        if not isinstance(value, list) or not value:
            self.fail(key, f"a non-empty list of [{what}] pairs", value if isinstance(value, list) else value)
        out = []
        for i, pt in enumerate(value):
            if (not isinstance(pt, list) or len(pt) != 2
                    or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in pt)):
                self.fail(f"{key}[{i}]", f"a pair [{what}] of numbers", pt)
            out.append((float(pt[0]), float(pt[1])))
        if sorted_first:
            for i in range(1, len(out)):
                if out[i][0] < out[i - 1][0]:
                    self.fail(f"{key}[{i}]", f"times sorted ascending (t >= {out[i - 1][0]:g})", value[i])
        return tuple(out)


def _show(v) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return "an empty list" if not v else "a list"
    return repr(v)


def _criteria(v: _V, data: dict) -> tuple[Criterion, ...]:
    """[pass] keys (the resolution of hil_sim/metrics.py): ``max_X`` -> X <= v and ``min_X`` ->
    X >= v when X is a metric, else the key itself is the metric (``max_abs_beta_deg``); a bare
    numeric metric is an upper bound; completed / path_end_reached take true or false."""
    if not isinstance(data, dict):
        v.fail("pass", "a table", data)
    numeric = METRICS + EXTRA_METRICS
    out = []
    for k, val in data.items():
        key = f"pass.{k}"
        if k in BOOL_METRICS:
            out.append(Criterion(k, k, "==", v.boolean(val, key)))
            continue
        if k.startswith("min_") and k[4:] in numeric:
            metric, op = k[4:], ">="
        elif k.startswith("max_") and k[4:] in numeric:
            metric, op = k[4:], "<="
        elif k in numeric:
            metric, op = k, ">=" if k.startswith("min_") else "<="
        else:
            v.fail(key, "max_<metric>, min_<metric>, a metric name or completed / path_end_reached, with a "
                   "metric among " + ", ".join(METRICS) + " (unknown key)", k)
        out.append(Criterion(k, metric, op, v.number(val, key)))
    return tuple(out)


def scenario_from_dict(data: dict, source: str = "<scenario>") -> Scenario:
    """Validate a parsed TOML document into a Scenario (ScenarioError on any problem)."""
    v = _V(source)
    v.table(data, "", ("name", "description", "duration_s", "seed", "initial", "road", "driver", "ecu",
                       "sensors", "pass"))
    if "name" not in data:
        v.fail("name", "a scenario name (required key)", "nothing")
    if "duration_s" not in data:
        v.fail("duration_s", "a duration in seconds (required key)", "nothing")
    name = v.string(data["name"], "name")
    description = v.string(data["description"], "description") if "description" in data else ""
    duration = v.number(data["duration_s"], "duration_s", lo=0.0, lo_open=True, what="a duration > 0 s")
    seed = v.integer(data.get("seed", 0), "seed", lo=0)

    ini = v.table(data.get("initial", {}), "initial", ("speed_kph",))
    initial = InitialSpec(v.number(ini.get("speed_kph", 0.0), "initial.speed_kph", lo=0.0, hi=250.0))

    rd = v.table(data.get("road", {}), "road", ("mu", "zone"))
    mu = v.mu(rd.get("mu", 1.0), "road.mu")
    zones = []
    raw_zones = rd.get("zone", [])
    if not isinstance(raw_zones, list):
        v.fail("road.zone", "an array of tables [[road.zone]]", raw_zones)
    for i, z in enumerate(raw_zones):
        kz = f"road.zone[{i}]"
        v.table(z, kz, ("x_min", "x_max", "y_min", "y_max", "mu"))
        for k in ("x_min", "x_max", "mu"):
            if k not in z:
                v.fail(f"{kz}.{k}", "a number (required key)", "nothing")
        x0 = v.number(z["x_min"], f"{kz}.x_min")
        x1 = v.number(z["x_max"], f"{kz}.x_max")
        y0 = v.number(z.get("y_min", -1e6), f"{kz}.y_min")
        y1 = v.number(z.get("y_max", 1e6), f"{kz}.y_max")
        if x1 <= x0:
            v.fail(f"{kz}.x_max", f"a number > x_min = {x0:g}", z["x_max"])
        if y1 <= y0:
            v.fail(f"{kz}.y_max", f"a number > y_min = {y0:g}", z.get("y_max"))
        zones.append(Zone(x0, x1, y0, y1, v.mu(z["mu"], f"{kz}.mu")))
    road = RoadSpec(mu, tuple(zones))

    drv = v.table(data.get("driver", {}), "driver", ("longitudinal", "lateral"))
    lg = v.table(drv.get("longitudinal", {"mode": "pedal", "points": [[0.0, 0.0]]}), "driver.longitudinal",
                 ("mode", "speed_kph", "points"))
    lmode = v.string(lg.get("mode"), "driver.longitudinal.mode", ("speed", "pedal"))
    if lmode == "speed":
        if "speed_kph" not in lg:
            v.fail("driver.longitudinal.speed_kph", "a target speed in km/h for mode \"speed\"", "nothing")
        if "points" in lg:
            v.fail("driver.longitudinal.points", "no points for mode \"speed\" (use speed_kph)", "points")
        longitudinal = LongitudinalSpec("speed", v.number(lg["speed_kph"], "driver.longitudinal.speed_kph",
                                                          lo=0.0, hi=250.0), ())
    else:
        if "speed_kph" in lg:
            v.fail("driver.longitudinal.speed_kph", "no speed_kph for mode \"pedal\" (use points)", lg["speed_kph"])
        if "points" not in lg:
            v.fail("driver.longitudinal.points", "a pedal profile [[t_s, pedal_pct], ...] for mode \"pedal\"",
                   "nothing")
        pts = v.points(lg["points"], "driver.longitudinal.points", "t_s, pedal_pct", True)
        for i, (t, ped) in enumerate(pts):
            if t < 0:
                v.fail(f"driver.longitudinal.points[{i}]", "t_s >= 0", [t, ped])
            if not 0.0 <= ped <= 100.0:
                v.fail(f"driver.longitudinal.points[{i}]", "pedal_pct in [0, 100]", [t, ped])
        longitudinal = LongitudinalSpec("pedal", None, pts)

    lt = v.table(drv.get("lateral", {"mode": "none"}), "driver.lateral", ("mode", "path", "points", "preview_time_s"))
    amode = v.string(lt.get("mode"), "driver.lateral.mode", ("path", "steer", "none"))
    preview = None
    if "preview_time_s" in lt:
        if amode != "path":
            v.fail("driver.lateral.preview_time_s", "preview_time_s only with mode \"path\"", lt["preview_time_s"])
        preview = v.number(lt["preview_time_s"], "driver.lateral.preview_time_s", lo=0.05, hi=5.0)
    if amode == "path":
        if ("path" in lt) == ("points" in lt):
            v.fail("driver.lateral.path", "exactly one of path = NAME or points = [[x_m, y_m], ...] for mode \"path\"",
                   "both" if "path" in lt else "nothing")
        if "path" in lt:
            lateral = LateralSpec("path", v.string(lt["path"], "driver.lateral.path", PATHS), (), preview)
        else:
            pts = v.points(lt["points"], "driver.lateral.points", "x_m, y_m", False)
            if len(pts) < 2:
                v.fail("driver.lateral.points", "at least 2 path points", lt["points"])
            lateral = LateralSpec("path", None, pts, preview)
    elif amode == "steer":
        if "path" in lt:
            v.fail("driver.lateral.path", "no path for mode \"steer\" (use points)", lt["path"])
        if "points" not in lt:
            v.fail("driver.lateral.points", "a steering profile [[t_s, steering_wheel_deg], ...] for mode \"steer\"",
                   "nothing")
        lateral = LateralSpec("steer", None, v.points(lt["points"], "driver.lateral.points",
                                                      "t_s, steering_wheel_deg", True))
    else:
        for k in ("path", "points"):
            if k in lt:
                v.fail(f"driver.lateral.{k}", f"no {k} for mode \"none\"", lt[k])
        lateral = LateralSpec("none")

    ec = v.table(data.get("ecu", {}), "ecu", ("controller", "yaw_ref_limit", "slip_control", "fx_adjust",
                                             "tv_enable", "mz_ftv_surface"))
    ecu = EcuSpec(
        controller=v.string(ec.get("controller", "wosa"), "ecu.controller", CONTROLLERS),
        yaw_ref_limit=v.boolean(ec.get("yaw_ref_limit", True), "ecu.yaw_ref_limit"),
        slip_control=v.boolean(ec.get("slip_control", True), "ecu.slip_control"),
        fx_adjust=v.boolean(ec.get("fx_adjust", True), "ecu.fx_adjust"),
        tv_enable=v.boolean(ec.get("tv_enable", True), "ecu.tv_enable"),
        mz_ftv_surface=v.string(ec.get("mz_ftv_surface", "linear"), "ecu.mz_ftv_surface"),
    )
    sn = v.table(data.get("sensors", {}), "sensors", ("noise", "bias"))
    sensors = SensorSpec(v.boolean(sn.get("noise", False), "sensors.noise"),
                         v.boolean(sn.get("bias", False), "sensors.bias"))
    criteria = _criteria(v, data.get("pass", {}))
    return Scenario(name=name, duration_s=duration, seed=seed, description=description, initial=initial,
                    road=road, driver=DriverSpec(longitudinal, lateral), ecu=ecu, sensors=sensors,
                    pass_criteria=criteria, source=source)


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A file path as given, or a shipped scenario name -> its file."""
    from hil_sim.core.dbc import scenarios_dir

    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or "/" in str(name_or_path):
        if not p.is_file():
            raise ScenarioError(f"{p}: file: expected an existing scenario file, got nothing at that path")
        return p
    candidate = scenarios_dir() / f"{name_or_path}.toml"
    if not candidate.is_file():
        known = ", ".join(list_scenarios()) or "none"
        raise ScenarioError(f"{name_or_path}: scenario: expected a shipped scenario name ({known}) or a .toml path, "
                            f"got an unknown name")
    return candidate


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario by shipped name or path."""
    path = resolve_scenario_path(name_or_path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: toml: expected valid TOML, got {str(exc).splitlines()[0]}") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: file: expected a readable file, got {exc.strerror}") from None
    return scenario_from_dict(data, source=str(path))


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios, sorted."""
    from hil_sim.core.dbc import scenarios_dir

    d = scenarios_dir()
    return sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []


def apply_overrides(scenario: Scenario, *, controller: str | None = None, duration_s: float | None = None,
                    seed: int | None = None, mu: float | None = None, yaw_ref_limit: bool | None = None,
                    slip_control: bool | None = None, fx_adjust: bool | None = None,
                    tv_enable: bool | None = None, mz_ftv_surface: str | None = None,
                    noise: bool | None = None) -> Scenario:
    """A copy with command-line overrides applied (None = keep); validated like the file."""
    v = _V(f"{scenario.source or scenario.name} (override)")
    ecu = scenario.ecu
    if controller is not None:
        ecu = replace(ecu, controller=v.string(controller, "ecu.controller", CONTROLLERS))
    for k, val in (("yaw_ref_limit", yaw_ref_limit), ("slip_control", slip_control), ("fx_adjust", fx_adjust),
                   ("tv_enable", tv_enable)):
        if val is not None:
            ecu = replace(ecu, **{k: v.boolean(val, f"ecu.{k}")})
    if mz_ftv_surface is not None:
        ecu = replace(ecu, mz_ftv_surface=v.string(mz_ftv_surface, "ecu.mz_ftv_surface"))
    out = replace(scenario, ecu=ecu)
    if duration_s is not None:
        out = replace(out, duration_s=v.number(duration_s, "duration_s", lo=0.0, lo_open=True, what="a duration > 0 s"))
    if seed is not None:
        out = replace(out, seed=v.integer(seed, "seed", lo=0))
    if mu is not None:
        out = replace(out, road=replace(out.road, mu=v.mu(mu, "road.mu")))
    if noise is not None:
        out = replace(out, sensors=replace(out.sensors, noise=v.boolean(noise, "sensors.noise")))
    return out
