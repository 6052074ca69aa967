"""The campaign matrix (TOML) -> the runs, validated with one-line errors naming the key.

    name = "fault-matrix"
    scenarios = ["launch-low-mu", "dlc-low-mu", "iso3888-1"]
    controllers = ["wosa"]          # optional (default: the scenario's own controller)
    seeds = [1]                     # optional (default: the scenario's own seed)
    duration_s = 8.0                # optional override
    baseline = true                 # optional: one run without faults per scenario
    overrides = { noise = true }    # optional: scenario overrides of every run
                                    # (hil_sim.campaign.runs.SCENARIO_OVERRIDES: noise, mu, ...)
    [[fault]]
    spec = "drop:VCU_AxleReq_F@2.0-2.5"
    # expect = {...}                # optional override of the reaction table's row

Runs = scenarios x (baseline + faults) x controllers x seeds, in that order.
"""
from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

TOP_KEYS = ("name", "scenarios", "controllers", "seeds", "duration_s", "baseline", "overrides", "fault")
FAULT_KEYS = ("spec", "expect")


class MatrixError(ValueError):
    """A bad matrix file; the message is one line naming the key."""


@dataclass(frozen=True)
class Job:
    index: int
    scenario: str                   # as given (name or path)
    scenario_path: str
    controller: str                 # resolved: the matrix's or the scenario's own
    seed: int                       # resolved
    fault: str                      # "" = baseline
    duration_s: float | None
    expect: dict = field(default_factory=dict)
    overrides: dict = field(default_factory=dict)     # scenario overrides (runs.run_bench's keywords)

    @property
    def key(self) -> str:
        """A folder name, unique in the campaign."""
        f = self.fault or "baseline"
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in f)
        return f"{self.index:03d}-{Path(self.scenario).stem}-{self.controller}-s{self.seed}-{safe}"[:120]

    def dry_run_line(self) -> str:
        over = "".join(f" {k}={json.dumps(v)}" for k, v in sorted(self.overrides.items()))
        return f"{self.scenario} {self.controller} {self.seed} {self.fault or '-'}{over}"

    def to_dict(self) -> dict:
        return {"index": self.index, "scenario": self.scenario, "scenario_path": self.scenario_path,
                "controller": self.controller, "seed": self.seed, "fault": self.fault,
                "duration_s": self.duration_s, "expect": self.expect, "overrides": self.overrides}

    @classmethod
    def from_dict(cls, d: dict) -> "Job":
        return cls(**d)


@dataclass
class Matrix:
    name: str
    jobs: list[Job]
    path: Path


def load_matrix(path: str | Path) -> Matrix:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise MatrixError(f"{p}: cannot read ({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise MatrixError(f"{p}: not valid TOML ({exc})") from None
    return parse_matrix(data, p)


def _list_of(data: dict, key: str, typ, where: str) -> list | None:
    if key not in data:
        return None
    v = data[key]
    if not isinstance(v, list) or not all(isinstance(x, typ) and not isinstance(x, bool) for x in v):
        raise MatrixError(f"{where}: {key}: expected a list of {typ.__name__}")
    return v


def parse_matrix(data: dict, path: Path) -> Matrix:
    from ecu.vcu.options import CONTROLLERS
    from hil_sim.core.dbc import load_dbc
    from hil_sim.core.faults import FaultError, FaultSpec
    from hil_sim.campaign.runs import SCENARIO_OVERRIDES
    from hil_sim.scenario import ScenarioError, apply_overrides, load_scenario, resolve_scenario_path

    from hil_sim.campaign.expect import ExpectationError, apply_override, Expectation

    where = str(path)
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        raise MatrixError(f"{where}: unknown key {unknown[0]!r}; expected {', '.join(TOP_KEYS)}")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise MatrixError(f"{where}: name: expected a non-empty string")
    scenarios = _list_of(data, "scenarios", str, where)
    if not scenarios:
        raise MatrixError(f"{where}: scenarios: expected a non-empty list of scenario names or paths "
                          f"(empty product)")
    controllers = _list_of(data, "controllers", str, where)
    for c in controllers or []:
        if c not in CONTROLLERS:
            raise MatrixError(f"{where}: controllers: unknown controller {c!r}; expected one of {', '.join(CONTROLLERS)}")
    seeds = _list_of(data, "seeds", int, where)
    if seeds is not None and any(s < 0 for s in seeds):
        raise MatrixError(f"{where}: seeds: expected integers >= 0")
    duration = data.get("duration_s")
    if duration is not None and (isinstance(duration, bool) or not isinstance(duration, (int, float)) or duration <= 0):
        raise MatrixError(f"{where}: duration_s: expected a positive number of seconds, got {duration!r}")
    baseline = data.get("baseline", False)
    if not isinstance(baseline, bool):
        raise MatrixError(f"{where}: baseline: expected true or false")
    overrides = data.get("overrides", {})
    if not isinstance(overrides, dict):
        raise MatrixError(f"{where}: overrides: expected a table, e.g. overrides = {{ noise = true }}")
    bad = sorted(set(overrides) - set(SCENARIO_OVERRIDES))
    if bad:
        raise MatrixError(f"{where}: overrides: unknown key {bad[0]!r}; expected {', '.join(SCENARIO_OVERRIDES)}")
    faults_raw = data.get("fault", [])
    if not isinstance(faults_raw, list):
        raise MatrixError(f"{where}: fault: expected [[fault]] tables")
    names = tuple(m.name for m in load_dbc().messages)
    faults = []
    for i, f in enumerate(faults_raw):
        at = f"{where}: fault[{i}]"
        if not isinstance(f, dict):
            raise MatrixError(f"{at}: expected a table with spec = \"KIND:TARGET@START[-END]\"")
        bad = [k for k in f if k not in FAULT_KEYS]
        if bad:
            raise MatrixError(f"{at}: unknown key {bad[0]!r}; expected {', '.join(FAULT_KEYS)}")
        if not isinstance(f.get("spec"), str):
            raise MatrixError(f"{at}: spec: expected a fault spec string")
        try:
            FaultSpec.parse(f["spec"], names)
        except FaultError as exc:
            raise MatrixError(f"{at}: spec: {exc}") from None
        expect = f.get("expect", {})
        if not isinstance(expect, dict):
            raise MatrixError(f"{at}: expect: expected a table")
        try:
            apply_override(Expectation(), expect) if expect else None
        except ExpectationError as exc:
            raise MatrixError(f"{at}: {exc}") from None
        faults.append((f["spec"], expect))
    variants = ([("", {})] if baseline else []) + faults
    if not variants:
        raise MatrixError(f"{where}: fault: no [[fault]] and baseline = false: empty product")
    jobs: list[Job] = []
    for sname in scenarios:
        try:
            sp = resolve_scenario_path(sname)
            sc = load_scenario(sp)
        except ScenarioError as exc:
            raise MatrixError(f"{where}: scenarios: {exc}") from None
        try:
            apply_overrides(sc, **overrides)          # the run's own check, once here
        except (ScenarioError, TypeError) as exc:
            raise MatrixError(f"{where}: overrides: {exc}") from None
        for spec, expect in variants:
            for ctl in controllers or [sc.ecu.controller]:
                for seed in seeds if seeds is not None else [sc.seed]:
                    jobs.append(Job(len(jobs), sname, str(sp), ctl, int(seed), spec,
                                    float(duration) if duration is not None else None, dict(expect),
                                    dict(overrides)))
    if not jobs:
        raise MatrixError(f"{where}: controllers/seeds: an empty list gives an empty product")
    return Matrix(name, jobs, path)


def code_version() -> str:
    """A hash of the installed code (every .py file of the packages, and the package data)."""
    import ecu
    import hil_sim
    import plant

    h = hashlib.sha256()
    for pkg in (ecu, plant, hil_sim):
        root = Path(pkg.__file__).resolve().parent
        for f in sorted(root.rglob("*")):
            if f.suffix in (".py", ".toml", ".dbc") and "__pycache__" not in f.parts:
                h.update(str(f.relative_to(root)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()


def input_hash(job: Job, code: str) -> str:
    """What a finished run depends on: the matrix row, the scenario file, the calibration, the code."""
    from hil_sim.core.dbc import dbc_path

    h = hashlib.sha256(json.dumps({k: v for k, v in job.to_dict().items() if k != "index"},
                                  sort_keys=True).encode())
    h.update(Path(job.scenario_path).read_bytes())
    import ecu

    for f in sorted((Path(ecu.__file__).resolve().parent / "data").rglob("*.toml")):
        h.update(f.read_bytes())        # calibration and reaction table
    h.update(Path(dbc_path()).read_bytes())
    h.update(code.encode())
    return h.hexdigest()
