"""Scenario files: TOML -> a validated, frozen `Scenario` (typed-config layer).

`load_scenario(name_or_path)`: a path to a .toml file, or a name resolved in
`hil_sim.core.dbc.scenarios_dir()` ("dlc-low-mu" -> scenarios/dlc-low-mu.toml).
Every error is a `ScenarioError` with ONE line: `<file>: <key>: expected <what>, got <what>`.

A scenario composes the plant's setup types (`plant.setup`: duration, seed, [initial],
[road] with [[road.zone]], [driver.*], [sensors]; the keys are documented there), the
VCU's options (`ecu.vcu.options.VcuOptions`: the [ecu] table) and its own keys:

    name = "dlc-low-mu"            # str, required
    description = "..."            # str, optional (one line, shown by `hil-sim scenarios`)
    [ecu] controller = "wosa"|"nlmpc"|"flc"|"smc"|"off", yaw_ref_limit, slip_control,
          fx_adjust, tv_enable (bools, default true), mz_ftv_surface = "linear" | a named surface
    [pass] max_<metric> = v (metric <= v), min_<metric> = v (metric >= v), completed = true,
           path_end_reached = true; a key that is itself a metric (max_abs_beta_deg = 3,
           yaw_rate_mse = 0.01) is an upper bound (the metrics: `hil_sim.metric_registry`).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import msgspec

from ecu.vcu.options import VcuOptions
from hil_sim import metric_registry
from hil_sim.core.config import Config, ConfigError, Range, convert, invalid, read_toml, to_builtins
from plant.setup import DriverSetup, InitialSetup, PlantSetup, RoadSetup, SensorSetup

class ScenarioError(ValueError):
    """A scenario file is wrong; the message is one line naming file, key and expectation."""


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


def _criteria(table: dict) -> tuple[Criterion, ...]:
    out = []
    for k, val in table.items():
        try:
            metric, op = metric_registry.criterion(k)
        except metric_registry.CriterionError as exc:
            raise invalid(f"pass.{k}", f"{exc} (unknown key)", k) from None
        if op == "==":
            if not isinstance(val, bool):
                raise invalid(f"pass.{k}", "true or false", val)
        elif isinstance(val, bool):
            raise invalid(f"pass.{k}", "a number", val)
        out.append(Criterion(k, metric, op, val if isinstance(val, bool) else float(val)))
    return tuple(out)


MAX_DURATION_S = 3600.0     # one bench run: at most an hour of simulated time (the recording ~1 MB/s)


class Scenario(Config):
    name: Annotated[str, Range(min_length=1)]
    duration_s: Annotated[float, Range(gt=0.0, le=MAX_DURATION_S,
                                       extra={"expected": f"a duration > 0 s and <= {MAX_DURATION_S:g} s"})]
    seed: Annotated[int, Range(ge=0)] = 0
    description: str = ""
    initial: InitialSetup = msgspec.field(default_factory=InitialSetup)
    road: RoadSetup = msgspec.field(default_factory=RoadSetup)
    driver: DriverSetup = msgspec.field(default_factory=DriverSetup)
    ecu: VcuOptions = msgspec.field(default_factory=VcuOptions)
    sensors: SensorSetup = msgspec.field(default_factory=SensorSetup)
    pass_table: dict[str, float | bool] = msgspec.field(default_factory=dict, name="pass")
    source: str = ""

    def __post_init__(self):
        _criteria(self.pass_table)          # refuses unknown criteria at load time

    @property
    def pass_criteria(self) -> tuple[Criterion, ...]:
        return _criteria(self.pass_table)

    def plant_setup(self) -> PlantSetup:
        """The plant's part (what `python -m plant --setup` reads)."""
        return PlantSetup(duration_s=self.duration_s, seed=self.seed, initial=self.initial, road=self.road,
                          driver=self.driver, sensors=self.sensors)

    def to_dict(self) -> dict:
        """Plain dict (for /bench/meta and scenario.json; the layout of earlier recordings)."""
        lon, lat = self.driver.longitudinal, self.driver.lateral
        return {
            "name": self.name, "duration_s": self.duration_s, "seed": self.seed,
            "description": self.description,
            "initial": {"speed_kph": self.initial.speed_kph},
            "road": {"mu": self.road.mu,
                     "zones": [{"x_min_m": z.x_min, "x_max_m": z.x_max, "y_min_m": z.y_min, "y_max_m": z.y_max,
                                "mu": z.mu} for z in self.road.zones]},
            "driver": {
                "longitudinal": {"mode": lon.mode, "speed_kph": lon.speed_kph,
                                 "points": [list(p) for p in lon.points or ()]},
                "lateral": {"mode": lat.mode, "path": lat.path, "points": [list(p) for p in lat.points or ()],
                            "preview_time_s": lat.preview_time_s},
            },
            "ecu": to_builtins(self.ecu),
            "sensors": {"noise": self.sensors.noise, "bias": self.sensors.bias},
            "pass_criteria": [{"key": c.key, "metric": c.metric, "op": c.op, "value": c.value}
                              for c in self.pass_criteria],
            "source": self.source,
        }


def scenario_from_dict(data: dict, source: str = "<scenario>") -> Scenario:
    """Validate a parsed TOML document into a Scenario (ScenarioError on any problem)."""
    if isinstance(data, dict) and "source" in data:
        raise ScenarioError(f"{source}: source: expected a scenario key, got a key the loader sets itself")
    try:
        sc = convert(data, Scenario, source)
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None
    return msgspec.structs.replace(sc, source=source)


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
        data = read_toml(path, "scenario file")
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None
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
    data = to_builtins(msgspec.structs.replace(scenario, source=""))
    del data["source"]
    ecu = {"controller": controller, "yaw_ref_limit": yaw_ref_limit, "slip_control": slip_control,
           "fx_adjust": fx_adjust, "tv_enable": tv_enable, "mz_ftv_surface": mz_ftv_surface}
    data["ecu"].update({k: v for k, v in ecu.items() if v is not None})
    for key, value in (("duration_s", duration_s), ("seed", seed)):
        if value is not None:
            data[key] = value
    if mu is not None:
        data["road"]["mu"] = mu
    if noise is not None:
        data["sensors"]["noise"] = noise
    out = scenario_from_dict(data, source=f"{scenario.source or scenario.name} (override)")
    return msgspec.structs.replace(out, source=scenario.source)

