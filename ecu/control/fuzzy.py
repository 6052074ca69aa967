"""Fuzzy rule sets: designed with scikit-fuzzy, run as lookup tables.

A rule set is a TOML file in ``ecu/data/fuzzy/``. At start-up it is built as
a scikit-fuzzy ``skfuzzy.control`` system (Antecedent/Consequent/Rule/
ControlSystemSimulation), evaluated over a grid and compiled into a
`LookupTable` (1-D linear or 2-D bilinear interpolation), because skfuzzy's
inference costs milliseconds per call and the VCU task runs every 10 ms.
`FuzzyRuleSet.infer_skfuzzy` stays available as the slow reference that the
tests compare the tables against.

TOML schema (one or two ``[[inputs]]``, one ``[output]``)::

    name = "split_ax"                  # must equal the file stem
    description = "what it is for, which figure of the dissertation"
    lut_points = 201                   # optional: grid points per input (default 201)

    [[inputs]]
    name = "ax_m_s2"                   # unit-suffixed name
    universe = [-8.0, 8.0]             # [min, max]; inputs outside are clamped
    step = 0.01                        # skfuzzy universe resolution
    [inputs.sets]                      # membership functions, by label
    NB = { trapmf = [-8.0, -8.0, -6.0, -3.0] }
    Z  = { trimf = [-3.0, 0.0, 3.0] }
    # also: gaussmf = [mean, sigma]

    [output]
    name = "front_share"
    universe = [0.3, 0.7]
    step = 0.0005
    defuzzify = "centroid"             # optional: centroid|bisector|mom|som|lom
    [output.sets]
    HIGH = { trimf = [0.55, 0.65, 0.75] }

    rules = [ "NB -> HIGH", "Z -> MID" ]   # top-level key (write it before the tables);
                                           # two inputs: "NB, PS -> HIGH" (AND)

Every point of each input universe must be covered by some set (else
skfuzzy has no rule firing there); `load_rule_set` checks this.
"""
from __future__ import annotations

import bisect
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import numpy as np

from hil_sim.core.cachedir import cache_dir as shared_cache_dir
from hil_sim.core.config import Config, ConfigError, Positive, Range, convert, read_toml

FUZZY_DIR = Path(__file__).resolve().parent.parent / "data" / "fuzzy"
_MF_KINDS = {"trimf": 3, "trapmf": 4, "gaussmf": 2}


class FuzzyDefinitionError(ValueError):
    """A fuzzy rule-set file is malformed."""


@dataclass(frozen=True)
class Variable:
    name: str
    lo: float
    hi: float
    step: float
    sets: dict            # label -> (kind, params tuple)


def _membership(kind: str, params, x: np.ndarray) -> np.ndarray:
    import skfuzzy as fuzz
    if kind == "trimf":
        return fuzz.trimf(x, list(params))
    if kind == "trapmf":
        return fuzz.trapmf(x, list(params))
    return fuzz.gaussmf(x, params[0], params[1])


def _universe(v: Variable) -> np.ndarray:
    n = int(round((v.hi - v.lo) / v.step)) + 1
    return np.linspace(v.lo, v.hi, n)


class VariableFile(Config):
    """An ``[[inputs]]`` or the ``[output]`` table of a rule-set file."""

    name: Annotated[str, Range(min_length=1)]
    universe: tuple[float, float]
    step: Positive
    sets: dict[str, dict[str, tuple[float, ...]]]
    defuzzify: Literal["centroid", "bisector", "mom", "som", "lom"] | None = None   # output only


class RuleSetFile(Config, kw_only=True):
    """A rule-set file (schema in the module docstring)."""

    name: str | None = None
    description: str = ""
    lut_points: Annotated[int, Range(ge=2)] = 201
    inputs: Annotated[tuple[VariableFile, ...], Range(min_length=1, max_length=2)]
    output: VariableFile
    rules: tuple[str, ...] = ()


def _parse_variable(d: VariableFile, where: str) -> Variable:
    lo, hi = d.universe
    if not hi > lo:
        raise FuzzyDefinitionError(f"{where}: need universe max > min and step > 0")
    sets = {}
    for label, spec in d.sets.items():
        if len(spec) != 1:
            raise FuzzyDefinitionError(
                f"{where}.sets.{label}: expected one of {{trimf|trapmf|gaussmf = [...]}}")
        (kind, params), = spec.items()
        if kind not in _MF_KINDS or len(params) != _MF_KINDS[kind]:
            raise FuzzyDefinitionError(
                f"{where}.sets.{label}: '{kind}' with {len(params)} numbers; expected "
                + ", ".join(f"{k} with {n}" for k, n in _MF_KINDS.items()))
        if kind != "gaussmf" and list(params) != sorted(params):
            raise FuzzyDefinitionError(f"{where}.sets.{label}: breakpoints must be non-decreasing")
        sets[label] = (kind, params)
    if not sets:
        raise FuzzyDefinitionError(f"{where}: no sets")
    return Variable(d.name, lo, hi, d.step, sets)


class LookupTable:
    """Compiled rule set: ``table(x)`` or ``table(x1, x2)``; clamps to the universe."""

    def __init__(self, name: str, grids: list[np.ndarray], values: np.ndarray):
        self.name = name
        self.grids = [np.asarray(g, dtype=float) for g in grids]
        self.values = np.asarray(values, dtype=float)
        self.ndim = len(self.grids)
        self._g = [g.tolist() for g in self.grids]
        self._v = self.values.tolist()
        self.output_range = (float(self.values.min()), float(self.values.max()))

    @staticmethod
    def _locate(g: list, x: float) -> tuple[int, float]:
        if x <= g[0]:
            return 0, 0.0
        if x >= g[-1]:
            return len(g) - 2, 1.0
        i = bisect.bisect_right(g, x) - 1
        return i, (x - g[i]) / (g[i + 1] - g[i])

    def __call__(self, x, x2=None):
        if self.ndim == 1:
            if type(x) is not float:
                if isinstance(x, np.ndarray):
                    return np.interp(x, self.grids[0], self.values)
                x = float(x)
            # _locate, inline (the VCU looks up ~7 tables per task): the same operations
            g, v = self._g[0], self._v
            if x <= g[0]:
                return v[0] + 0.0 * (v[1] - v[0])
            if x >= g[-1]:
                i = len(g) - 2
                return v[i] + 1.0 * (v[i + 1] - v[i])
            i = bisect.bisect_right(g, x) - 1
            f = (x - g[i]) / (g[i + 1] - g[i])
            return v[i] + f * (v[i + 1] - v[i])
        if x2 is None:
            raise TypeError(f"lookup table '{self.name}' has two inputs")
        if isinstance(x, np.ndarray) or isinstance(x2, np.ndarray):
            return np.vectorize(lambda a, b: self(float(a), float(b)))(x, x2)
        i, fi = self._locate(self._g[0], float(x))
        j, fj = self._locate(self._g[1], float(x2))
        v = self._v
        a = v[i][j] + fj * (v[i][j + 1] - v[i][j])
        b = v[i + 1][j] + fj * (v[i + 1][j + 1] - v[i + 1][j])
        return a + fi * (b - a)


class FuzzyRuleSet:
    """A rule set read from TOML, built as a skfuzzy control system."""

    def __init__(self, name: str, description: str, inputs: list[Variable], output: Variable,
                 rules: list[tuple[tuple[str, ...], str]], defuzzify: str, lut_points: int,
                 source: str = ""):
        self.name = name
        self.description = description
        self.inputs = inputs
        self.output = output
        self.rules = rules
        self.defuzzify = defuzzify
        self.lut_points = lut_points
        self.source = source
        self._sim = None

    # -- the slow reference ------------------------------------------------
    def _simulation(self):
        if self._sim is None:
            from skfuzzy import control as ctrl
            ants = []
            for v in self.inputs:
                a = ctrl.Antecedent(_universe(v), v.name)
                for label, (kind, p) in v.sets.items():
                    a[label] = _membership(kind, p, a.universe)
                ants.append(a)
            o = self.output
            cons = ctrl.Consequent(_universe(o), o.name, defuzzify_method=self.defuzzify)
            for label, (kind, p) in o.sets.items():
                cons[label] = _membership(kind, p, cons.universe)
            rules = []
            for labels, out in self.rules:
                term = ants[0][labels[0]]
                for a, lab in zip(ants[1:], labels[1:]):
                    term = term & a[lab]
                rules.append(ctrl.Rule(term, cons[out]))
            self._sim = ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules), clip_to_bounds=True,
                                                     cache=False)
        return self._sim

    def infer_skfuzzy(self, x, x2=None) -> float:
        """Crisp output of skfuzzy's own Mamdani inference (milliseconds per call)."""
        xs = (x,) if x2 is None else (x, x2)
        if len(xs) != len(self.inputs):
            raise TypeError(f"rule set '{self.name}' takes {len(self.inputs)} input(s)")
        sim = self._simulation()
        for v, val in zip(self.inputs, xs):
            sim.input[v.name] = min(max(float(val), v.lo), v.hi)
        with warnings.catch_warnings():          # skfuzzy 0.5 calls np.maximum with 3 positionals
            warnings.simplefilter("ignore", DeprecationWarning)
            sim.compute()
        return float(sim.output[self.output.name])

    # -- the table the ECU runs --------------------------------------------
    def compile(self, n_points: int | None = None) -> LookupTable:
        """Evaluate skfuzzy on an n-point grid per input into a `LookupTable`."""
        n = int(n_points or self.lut_points)
        if n < 2:
            raise ValueError("n_points must be >= 2")
        grids = [np.linspace(v.lo, v.hi, n) for v in self.inputs]
        if len(grids) == 1:
            vals = np.array([self.infer_skfuzzy(x) for x in grids[0]])
        else:
            vals = np.array([[self.infer_skfuzzy(a, b) for b in grids[1]] for a in grids[0]])
        return LookupTable(self.name, grids, vals)


def _check_coverage(v: Variable, where: str) -> None:
    u = _universe(v)
    total = np.zeros_like(u)
    for kind, p in v.sets.values():
        total = np.maximum(total, _membership(kind, p, u))
    if np.any(total <= 0.0):
        bad = u[np.argmax(total <= 0.0)]
        raise FuzzyDefinitionError(f"{where}: no set covers {v.name} = {bad:g}")


def load_rule_set(path: str | Path, *, check_coverage: bool = True) -> FuzzyRuleSet:
    """Read a rule-set TOML file (schema in the module docstring). ``check_coverage=False``:
    without the check that the input sets cover their universes (scikit-fuzzy's membership
    functions: its import alone costs half a second), for a file already checked."""
    p = Path(path)
    try:
        d = convert(read_toml(p, "fuzzy rule-set file"), RuleSetFile, str(p))
    except ConfigError as exc:
        raise FuzzyDefinitionError(str(exc)) from None
    name = d.name if d.name is not None else p.stem
    inputs = [_parse_variable(v, f"{p}: inputs[{i}]") for i, v in enumerate(d.inputs)]
    output = _parse_variable(d.output, f"{p}: output")
    defuzz = d.output.defuzzify or "centroid"
    rules = []
    for i, text in enumerate(d.rules):
        if "->" not in text:
            raise FuzzyDefinitionError(f"{p}: rules[{i}] = {text!r}; expected \"IN[, IN2] -> OUT\"")
        lhs, rhs = (s.strip() for s in text.split("->", 1))
        labels = tuple(s.strip() for s in lhs.split(","))
        if len(labels) != len(inputs):
            raise FuzzyDefinitionError(f"{p}: rules[{i}] '{text}' names {len(labels)} input set(s), "
                                       f"the rule set has {len(inputs)} input(s)")
        for v, lab in zip(inputs, labels):
            if lab not in v.sets:
                raise FuzzyDefinitionError(f"{p}: rules[{i}] '{text}': {v.name} has no set '{lab}' "
                                           f"(sets: {', '.join(v.sets)})")
        if rhs not in output.sets:
            raise FuzzyDefinitionError(f"{p}: rules[{i}] '{text}': {output.name} has no set '{rhs}'")
        rules.append((labels, rhs))
    if not rules:
        raise FuzzyDefinitionError(f"{p}: no rules")
    for v in inputs if check_coverage else ():
        _check_coverage(v, f"{p}: inputs '{v.name}'")
    return FuzzyRuleSet(name, d.description, inputs, output, rules, defuzz, d.lut_points, source=str(p))


_TABLES: dict[str, LookupTable] = {}


def cache_dir() -> Path | None:
    """Where compiled tables are kept between runs: the ``fuzzy`` folder of the bench's cache
    (`hil_sim.core.cachedir.cache_dir`, the one rule for ``HILSIM_CACHE_DIR``); None when the
    cache is off (``HILSIM_CACHE_DIR=off``)."""
    return shared_cache_dir("fuzzy")


def _cache_key(path: Path, n_points: int | None) -> str:
    import hashlib
    from importlib.metadata import PackageNotFoundError, version

    try:
        skfuzzy_version = version("scikit-fuzzy")     # without importing it (see compile_cached)
    except PackageNotFoundError:
        import skfuzzy

        skfuzzy_version = skfuzzy.__version__
    h = hashlib.sha256(path.read_bytes())
    h.update(f"|n={n_points}|skfuzzy={skfuzzy_version}|numpy={np.__version__}|v1".encode())
    return h.hexdigest()[:20]


def compile_cached(path: str | Path, n_points: int | None = None) -> LookupTable:
    """`load_rule_set(path).compile(n_points)`, reusing an earlier compilation of the
    very same file (content hash, grid size and library versions in the key).

    The table is still what scikit-fuzzy computes; the cache only saves the
    seconds that evaluating skfuzzy over the grid costs at every ECU start. The file is
    always parsed and its rules checked; the coverage check (scikit-fuzzy's membership
    functions) runs when the table is compiled: a cached table is of a file that passed it
    (the key is the file's content), so a cache hit does not import scikit-fuzzy."""
    path = Path(path)
    rule_set = load_rule_set(path, check_coverage=False)
    folder = cache_dir()
    file = None
    if folder is not None:
        file = folder / f"{rule_set.name}-{_cache_key(path, n_points)}.npz"
        try:
            with np.load(file) as z:
                grids = [z[f"g{i}"] for i in range(int(z["ndim"]))]
                return LookupTable(rule_set.name, grids, z["values"])
        except (OSError, KeyError, ValueError):
            pass
    rule_set = load_rule_set(path)           # with the coverage check, before it is compiled and cached
    table = rule_set.compile(n_points)
    if file is not None:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            tmp = file.with_suffix(f".{os.getpid()}.tmp.npz")
            np.savez(tmp, ndim=table.ndim, values=table.values,
                     **{f"g{i}": g for i, g in enumerate(table.grids)})
            os.replace(tmp, file)
        except OSError:
            pass                              # a read-only home is not an error
    return table


def load_table(name: str) -> LookupTable:
    """The compiled table of ``ecu/data/fuzzy/<name>.toml``, built once per process
    (and reused across processes through `compile_cached`)."""
    table = _TABLES.get(name)
    if table is None:
        table = compile_cached(FUZZY_DIR / f"{name}.toml")
        _TABLES[name] = table
    return table


def shipped_rule_sets() -> list[str]:
    """Names of the rule sets in ``ecu/data/fuzzy/``."""
    return sorted(p.stem for p in FUZZY_DIR.glob("*.toml"))


