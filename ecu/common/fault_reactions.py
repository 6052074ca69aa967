"""The fault reaction table (``ecu/data/fault_reactions.toml``) as data: one `Reaction` per fault class.

Pure data access, no bench code. ``load_reactions()`` validates the file: every ``fault``
parses with the fault grammar (`hil_sim.core.faults`), every ``dtc`` is in the bench's DTC
table (`hil_sim.core.dtc_table`) and stored by ``dtc_node``; ``match(spec)`` finds the row
of a concrete fault by its class ``KIND:TARGET`` (time window and parameters ignored: the
row's parameters are the size the limit was set for). The ECUs take their DTC codes and descriptions from the DTC table
(`rx_dtc_codes`), so a code is defined once.

    from ecu.common.fault_reactions import match
    from hil_sim.core.faults import FaultSpec
    r = match(FaultSpec.parse("drop:VCU_AxleReq_F@2.0-2.5"))
    r.dtc, r.dtc_node, r.detect_within_ms          # "U0100", "MCU_F", 40
"""
from __future__ import annotations

import functools
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from hil_sim.core.dtc_table import load_dtc_table
from hil_sim.core.faults import FaultError, FaultSpec

DEFAULT_PATH = Path(__file__).resolve().parent.parent / "data" / "fault_reactions.toml"
SAFE_STATES = ("beta_below_5deg", "stops_in_lane", "none")
DETECTABLE_WHEN = ("always", "moving", "cornering", "speed_change")
_KEYS = {"id", "fault", "dtc", "dtc_node", "detect_within_ms", "reaction", "safe_state", "note",
         "detectable_when"}


class ReactionTableError(ValueError):
    """The reaction table is malformed (one-line message naming the row and key)."""


@dataclass(frozen=True)
class SignalReaction:
    signal: str                 # "MESSAGE.Signal"
    value: str | float          # DBC value name (case-insensitive) or a number
    within_ms: float            # after the detection


@dataclass(frozen=True)
class Reaction:
    id: str
    fault: str                  # KIND:TARGET[,param=value...]
    spec: FaultSpec
    dtc: str                    # "" when no DTC is expected
    dtc_node: str
    detect_within_ms: float
    reaction: tuple[SignalReaction, ...] = ()
    safe_state: str = "none"
    note: str = ""
    detectable_when: str = "always"
    extra: dict = field(default_factory=dict)

    @property
    def kind(self) -> str:
        return self.spec.kind

    @property
    def target(self) -> str:
        return self.spec.target

    @property
    def detectable(self) -> bool:
        return bool(self.dtc)


def _row(i: int, raw: dict, dtcs: dict, where: str) -> Reaction:
    rid = raw.get("id")
    at = f"{where}: reaction {rid or i + 1}"
    if not isinstance(rid, str) or not rid:
        raise ReactionTableError(f"{at}: needs id = \"...\"")
    unknown = set(raw) - _KEYS
    if unknown:
        raise ReactionTableError(f"{at}: unknown key(s) {', '.join(sorted(unknown))}")
    for key in ("fault", "dtc", "dtc_node", "detect_within_ms", "safe_state"):
        if key not in raw:
            raise ReactionTableError(f"{at}: missing key {key!r}")
    try:
        spec = FaultSpec.parse(raw["fault"])
    except FaultError as exc:
        raise ReactionTableError(f"{at}: {exc}") from None
    if "@" in raw["fault"]:
        raise ReactionTableError(f"{at}: fault {raw['fault']!r} must not give a time window")
    dtc, node = raw["dtc"], raw["dtc_node"]
    if dtc:
        if dtc not in dtcs:
            raise ReactionTableError(f"{at}: dtc {dtc!r} is not in the DTC table")
        if node not in dtcs[dtc].nodes:
            raise ReactionTableError(f"{at}: dtc {dtc} is stored by {', '.join(dtcs[dtc].nodes)}, not {node!r}")
    if raw["safe_state"] not in SAFE_STATES:
        raise ReactionTableError(f"{at}: safe_state {raw['safe_state']!r}; expected one of {', '.join(SAFE_STATES)}")
    when = raw.get("detectable_when", "always")
    if when not in DETECTABLE_WHEN:
        raise ReactionTableError(f"{at}: detectable_when {when!r}; expected one of {', '.join(DETECTABLE_WHEN)}")
    limit = raw["detect_within_ms"]
    if isinstance(limit, bool) or not isinstance(limit, (int, float)) or limit < 0 or (dtc and limit <= 0):
        raise ReactionTableError(f"{at}: detect_within_ms must be a number > 0 (0 only without a dtc)")
    reactions = []
    for r in raw.get("reaction", []):
        if not isinstance(r, dict) or set(r) != {"signal", "value", "within_ms"} or "." not in str(r["signal"]):
            raise ReactionTableError(f"{at}: reaction entries are {{ signal = \"MSG.Signal\", value = ..., within_ms = N }}")
        reactions.append(SignalReaction(r["signal"], r["value"], float(r["within_ms"])))
    return Reaction(rid, raw["fault"], spec, dtc, node, float(limit), tuple(reactions), raw["safe_state"],
                    str(raw.get("note", "")), when)


def parse_reactions(data: dict, where: str = "reaction table") -> list[Reaction]:
    dtcs = load_dtc_table()
    rows = data.get("reaction")
    if not isinstance(rows, list) or not rows:
        raise ReactionTableError(f"{where}: no [[reaction]] rows")
    out = [_row(i, raw, dtcs, where) for i, raw in enumerate(rows)]
    seen: dict[str, str] = {}
    for r in out:
        if r.id in seen:
            raise ReactionTableError(f"{where}: id {r.id!r} used twice")
        key = _key(r.spec)
        if key in seen.values():
            raise ReactionTableError(f"{where}: reaction {r.id}: fault class {r.spec.kind}:{r.spec.target} twice")
        seen[r.id] = key
    return out


def _key(spec: FaultSpec) -> str:
    return f"{spec.kind}:{spec.target}"


@functools.lru_cache(maxsize=None)
def _load(path: str) -> tuple[Reaction, ...]:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ReactionTableError(f"{p}: {exc}") from None
    return tuple(parse_reactions(data, str(p)))


def load_reactions(path: str | Path | None = None) -> list[Reaction]:
    """Every row of the table (default ``ecu/data/fault_reactions.toml``), validated."""
    return list(_load(str(path or DEFAULT_PATH)))


def match(spec: FaultSpec, reactions: list[Reaction] | None = None) -> Reaction | None:
    """The row of fault class ``spec.kind:spec.target`` (None when the table has none)."""
    for r in reactions if reactions is not None else load_reactions():
        if r.spec.kind == spec.kind and r.spec.target == spec.target:
            return r
    return None


def rx_dtc_codes(message: str, node: str) -> str:
    """The lost-communication DTC that ``node`` stores for the supervised ``message``
    (from the DTC table: a ``U01xx`` code whose source names the message and whose nodes
    include ``node``)."""
    for code, d in load_dtc_table().items():
        if code.startswith("U01") and node in d.nodes and message in _sources(d.source, node):
            return code
    raise ReactionTableError(f"the DTC table has no lost-communication code of {message} at {node}")


def _sources(source: str, node: str) -> list[str]:
    """Message names of a ``source`` like ``"A, B"`` or ``"A (VCU), B (INV_F)"`` for ``node``."""
    out = []
    for part in source.split(","):
        part = part.strip()
        if "(" in part:
            name, who = part.split("(", 1)
            if who.rstrip(")").strip() != node:
                continue
            part = name.strip()
        out.append(part)
    return out


def dtc_for_source(source: str, node: str) -> str:
    """The DTC that ``node`` stores for ``source`` (the DTC table's ``source``, e.g.
    ``"INV_F_Fb.InvState"``)."""
    for code, d in load_dtc_table().items():
        if node in d.nodes and source in _sources(d.source, node):
            return code
    raise ReactionTableError(f"the DTC table has no code for {source} at {node}")
