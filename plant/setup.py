"""The plant's setup: road (with friction zones), driver, sensors and initial state, typed.

These are the plant's own types (typed-config layer, `hil_sim.core.config`); a scenario
(`hil_sim.scenario.Scenario`) composes them with its ECU options and pass criteria, and
the bench hands the plant its part as a `PlantSetup` (``python -m plant --setup FILE``).
The TOML/JSON keys (docs/design.md §7 "Scenarios"):

    duration_s = 12.0              # > 0
    seed = 1                       # sensor noise seed, >= 0
    [initial]  speed_kph = 120.0   # in [0, 250]
    [road]     mu = 0.5            # in (0, 1.5]
    [[road.zone]] x_min = .. x_max = .. y_min = .. y_max = .. mu = ..   # patches [m], the last wins
    [driver.longitudinal] mode = "speed" (speed_kph) | "pedal" (points = [[t_s, pedal_pct], ...])
    [driver.lateral] mode = "path" (path = NAME | points = [[x_m, y_m], ...], preview_time_s)
                          | "steer" (points = [[t_s, steering_wheel_deg], ...]) | "none"
    [sensors] noise = false, bias = false
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from hil_sim.core.config import MISSING, Config, ConfigError, Range, convert, invalid, read_toml, to_builtins
from plant.model.road import Road, Zone
from plant.paths import NAMED_PATHS

MU_MAX = 1.5
Mu = Annotated[float, Range(gt=0.0, le=MU_MAX, extra={"expected": f"a friction coefficient in (0, {MU_MAX:g}]"})]
Speed = Annotated[float, Range(ge=0.0, le=250.0)]
Points = tuple[tuple[float, float], ...]
PLANT_KEYS = ("duration_s", "seed", "initial", "road", "driver", "sensors")


class ZoneSetup(Config):
    """A rectangular friction patch in world coordinates [m]."""

    x_min: float
    x_max: float
    mu: Mu
    y_min: float = -1e6
    y_max: float = 1e6

    def __post_init__(self):
        if self.x_max <= self.x_min:
            raise invalid("x_max", f"a number > x_min = {self.x_min:g}", self.x_max)
        if self.y_max <= self.y_min:
            raise invalid("y_max", f"a number > y_min = {self.y_min:g}", self.y_max)

    def zone(self) -> Zone:
        return Zone(self.x_min, self.x_max, self.y_min, self.y_max, self.mu)


class RoadSetup(Config):
    mu: Mu = 1.0
    zones: tuple[ZoneSetup, ...] = msgspec.field(default=(), name="zone")

    def road(self) -> Road:
        return Road(self.mu, tuple(z.zone() for z in self.zones))


class InitialSetup(Config):
    speed_kph: Speed = 0.0


def _profile(points: Points | None, key: str, what: str) -> None:
    if not points:
        raise invalid(key, f"a non-empty list of [{what}] pairs", list(points) if points is not None else MISSING)


def _timed_profile(points: Points | None, what: str, mode: str) -> None:
    """A [[t_s, value], ...] profile (key ``points``): present, non-empty, times ascending."""
    if points is None:
        raise invalid("points", f'a profile [[{what}], ...] for mode "{mode}"')
    _profile(points, "points", what)
    _sorted(points, "points")


def _sorted(points: Points, key: str) -> None:
    for i in range(1, len(points)):
        if points[i][0] < points[i - 1][0]:
            raise invalid(f"{key}[{i}]", f"times sorted ascending (t >= {points[i - 1][0]:g})", list(points[i]))


class LongitudinalSetup(Config):
    mode: Literal["speed", "pedal"]
    speed_kph: Speed | None = None
    points: Points | None = None          # pedal: (t_s, pedal_pct)

    def __post_init__(self):
        if self.mode == "speed":
            if self.speed_kph is None:
                raise invalid("speed_kph", 'a target speed in km/h for mode "speed"')
            if self.points is not None:
                raise invalid("points", 'no points for mode "speed" (use speed_kph)', "points")
            return
        if self.speed_kph is not None:
            raise invalid("speed_kph", 'no speed_kph for mode "pedal" (use points)', self.speed_kph)
        _timed_profile(self.points, "t_s, pedal_pct", "pedal")
        for i, (t, pedal) in enumerate(self.points):
            if t < 0:
                raise invalid(f"points[{i}]", "t_s >= 0", [t, pedal])
            if not 0.0 <= pedal <= 100.0:
                raise invalid(f"points[{i}]", "pedal_pct in [0, 100]", [t, pedal])


class LateralSetup(Config):
    mode: Literal["path", "steer", "none"]
    path: str | None = None
    points: Points | None = None          # path: (x_m, y_m); steer: (t_s, steering_wheel_deg)
    preview_time_s: Annotated[float, Range(ge=0.05, le=5.0)] | None = None

    def __post_init__(self):
        if self.preview_time_s is not None and self.mode != "path":
            raise invalid("preview_time_s", 'preview_time_s only with mode "path"', self.preview_time_s)
        if self.mode == "path":
            if (self.path is None) == (self.points is None):
                raise invalid("path", 'exactly one of path = NAME or points = [[x_m, y_m], ...] for mode "path"',
                              "both" if self.path is not None else MISSING)
            if self.path is not None and self.path not in NAMED_PATHS:
                raise invalid("path", " | ".join(f'"{p}"' for p in NAMED_PATHS), self.path)
            if self.points is not None:
                _profile(self.points, "points", "x_m, y_m")
                if len(self.points) < 2:
                    raise invalid("points", "at least 2 path points", [list(p) for p in self.points])
        elif self.mode == "steer":
            if self.path is not None:
                raise invalid("path", 'no path for mode "steer" (use points)', self.path)
            _timed_profile(self.points, "t_s, steering_wheel_deg", "steer")
        else:
            for key in ("path", "points"):
                if getattr(self, key) is not None:
                    raise invalid(key, f'no {key} for mode "none"', getattr(self, key))


class DriverSetup(Config):
    longitudinal: LongitudinalSetup = msgspec.field(
        default_factory=lambda: LongitudinalSetup(mode="pedal", points=((0.0, 0.0),)))
    lateral: LateralSetup = msgspec.field(default_factory=lambda: LateralSetup(mode="none"))


class SensorSetup(Config):
    noise: bool = False
    bias: bool = False


class PlantSetup(Config):
    """Everything the plant process needs to run a manoeuvre."""

    duration_s: Annotated[float, Range(gt=0.0, extra={"expected": "a duration > 0 s"})]
    seed: Annotated[int, Range(ge=0)] = 0
    initial: InitialSetup = msgspec.field(default_factory=InitialSetup)
    road: RoadSetup = msgspec.field(default_factory=RoadSetup)
    driver: DriverSetup = msgspec.field(default_factory=DriverSetup)
    sensors: SensorSetup = msgspec.field(default_factory=SensorSetup)


class SetupError(ValueError):
    """A plant setup file is wrong (one line with file and key path)."""


def load_setup(path: str | Path) -> PlantSetup:
    """A `PlantSetup` from a JSON file (as the bench writes it) or from the plant tables of a
    scenario TOML file (the scenario's other tables are the bench's, checked there)."""
    p = Path(path)
    try:
        if p.suffix == ".json":
            try:
                data = json.loads(p.read_text())
            except OSError as exc:
                raise ConfigError(f"{p}: file: expected a readable setup file, got {exc.strerror or exc}") from None
            except json.JSONDecodeError as exc:
                raise ConfigError(f"{p}: json: expected valid JSON, got {exc.msg} at line {exc.lineno}") from None
        else:
            data = read_toml(p, "scenario file")
            if isinstance(data, dict):
                data = {k: v for k, v in data.items() if k in PLANT_KEYS}
        return convert(data, PlantSetup, str(p))
    except ConfigError as exc:
        raise SetupError(str(exc)) from None


def write_setup(setup: PlantSetup, path: str | Path) -> Path:
    """Write a setup as JSON (floats exactly: shortest repr round-trips)."""
    p = Path(path)
    p.write_text(json.dumps(to_builtins(setup), indent=1) + "\n")
    return p
