"""Faults injected at the CAN medium: the hook the medium calls for every frame.

Kinds (aliases in brackets):

* ``drop`` (``probability``, default 1): the frame never reaches the bus (target:
  message name/ID, or a node);
* ``delay`` (``delay_s``, or ``ms``; default 10 ms): the frame is queued that much later;
* ``corrupt`` (``probability``, default 1): byte 0 (the E2E CRC) is inverted, so
  receivers see a CRC error;
* ``freeze`` [``freeze_counter``]: byte 1 low nibble (the alive counter) is held
  at its value when the fault began; the CRC byte is left as sent;
* ``stale`` [``stale_repeat``, ``repeat``]: the data of the last frame of that ID
  before the fault began is sent again instead of the new data;
* ``babble``: frames of ID ``id`` (default 0x000, or the target when it names a
  message/ID) are injected at ``rate_hz`` (default: back to back, saturating the
  bus; 10 kHz on an unlimited-bitrate bus), from sender ``target``;
* ``busoff`` [``bus_off``]: a node's frames no longer reach the bus; each one
  counts as an error frame.

Targets: a CAN ID (int or "0x..."), a DBC message name, or a node name; a node
matches the frames of clients opened with that ``node=`` (case-insensitive) and
the IDs the DBC lists the node as transmitter of.

A fault is active for bus times ``start_s <= t < end_s`` (``end_s`` None or inf:
forever), counted from ``origin_ns`` (`FaultSet`; 0 but on a wall-clock bench, whose fault
times are the vehicle's: the bus server's ``fault_origin``). Probabilities draw from a generator seeded from the fault text (or the
``seed`` parameter), so a run with the same frames is affected the same way.
"""
from __future__ import annotations

import math
import random
import zlib
from dataclasses import dataclass, field

from hil_sim.core.faults import MAX_BABBLE_DLC, MAX_BABBLE_RATE_HZ, MAX_DELAY_MS, MAX_FAULT_TIME_S

from .frame import BusFrame
from .protocol import F_ERR, F_EXT, F_RTR

_ALIASES = {
    "drop": "drop", "delay": "delay", "corrupt": "corrupt", "crc": "corrupt",
    "freeze": "freeze", "freeze_counter": "freeze", "freeze-counter": "freeze", "freezecounter": "freeze",
    "stale": "stale", "stale_repeat": "stale", "stale-repeat": "stale", "repeat": "stale",
    "babble": "babble", "busoff": "busoff", "bus_off": "busoff", "bus-off": "busoff",
}
MEDIUM_KINDS = frozenset(_ALIASES)
BABBLE_UNLIMITED_RATE_HZ = 10_000.0
MAX_FAULTS = 64                  # medium faults active at once
MAX_TARGET = 64                  # characters of a target name
_MAX_PARAMS = 16


class MediumFaultError(ValueError):
    """A medium fault that cannot be applied (unknown kind, unresolvable target)."""


@dataclass
class MediumFault:
    """One medium fault: ``kind`` on ``target`` (message name, CAN ID or node) in [start_s, end_s)."""

    kind: str
    target: str | int
    start_s: float = 0.0
    end_s: float | None = None
    params: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "target": self.target, "start_s": self.start_s,
                "end_s": self.end_s, "params": dict(self.params)}

    @classmethod
    def from_obj(cls, obj) -> "MediumFault":
        """From a MediumFault, a dict, or any object with the same attributes (e.g. a FaultSpec)."""
        if isinstance(obj, cls):
            return obj
        get = obj.get if isinstance(obj, dict) else (lambda k, d=None: getattr(obj, k, d))
        try:
            end = get("end_s", None)
            end = None if end is None or math.isinf(_number(end, "end_s")) else float(end)
            params = get("params", {}) or {}
            if not isinstance(params, dict):
                raise MediumFaultError(f"medium fault params {type(params).__name__}: expected an object")
            fault = cls(kind=str(get("kind")), target=get("target"),
                        start_s=_number(get("start_s", 0.0) or 0.0, "start_s"), end_s=end, params=dict(params))
        except (TypeError, AttributeError) as exc:
            raise MediumFaultError(f"medium fault {str(obj)[:80]}: {exc}") from None
        fault.check()
        return fault

    def check(self) -> "MediumFault":
        """Raise MediumFaultError unless every field lies within its documented bound."""
        name = f"medium fault {self.kind}:{str(self.target)[:MAX_TARGET]}"
        if _ALIASES.get(str(self.kind).lower()) is None:
            raise MediumFaultError(f"{name}: unknown kind {str(self.kind)[:20]!r} "
                                   f"(expected one of {', '.join(sorted(set(_ALIASES.values())))})")
        t = self.target
        if type(t) is int:
            if not 0 <= t <= 0x1FFFFFFF:
                raise MediumFaultError(f"{name}: CAN ID out of range 0..0x1FFFFFFF")
        elif not isinstance(t, str) or not 0 < len(t) <= MAX_TARGET:
            raise MediumFaultError(f"{name}: target must be a CAN ID or a name of 1..{MAX_TARGET} characters")
        elif _parse_id(t) is not None and not 0 <= _parse_id(t) <= 0x1FFFFFFF:
            raise MediumFaultError(f"{name}: CAN ID out of range 0..0x1FFFFFFF")
        start = _number(self.start_s, "start_s")
        if not 0.0 <= start <= MAX_FAULT_TIME_S:
            raise MediumFaultError(f"{name}: start_s {start!r} outside 0..{MAX_FAULT_TIME_S:g} s")
        if self.end_s is not None and not (start < _number(self.end_s, "end_s") <= MAX_FAULT_TIME_S
                                           or math.isinf(self.end_s)):
            raise MediumFaultError(f"{name}: end_s {self.end_s!r} must be after start_s and at most "
                                   f"{MAX_FAULT_TIME_S:g} s")
        p = self.params
        if len(p) > _MAX_PARAMS:
            raise MediumFaultError(f"{name}: more than {_MAX_PARAMS} parameters")
        _bounded(p, "probability", 0.0, 1.0, name)
        _bounded(p, "delay_s", 0.0, MAX_DELAY_MS / 1000, name)
        _bounded(p, "delay", 0.0, MAX_DELAY_MS / 1000, name)
        _bounded(p, "ms", 0.0, MAX_DELAY_MS, name)
        rate = p.get("rate_hz")
        if rate is not None and rate != 0:
            _bounded(p, "rate_hz", 0.0, MAX_BABBLE_RATE_HZ, name)
            if rate <= 0:
                raise MediumFaultError(f"{name}: rate_hz must be > 0")
        _bounded(p, "id", 0, 0x1FFFFFFF, name, integer=True)
        _bounded(p, "dlc", 0, MAX_BABBLE_DLC, name, integer=True)
        _bounded(p, "seed", 0, 2**63 - 1, name, integer=True)
        return self

    def __str__(self) -> str:
        window = f"@{self.start_s:g}" + (f"-{self.end_s:g}" if self.end_s is not None else "")
        target = f"0x{self.target:X}" if isinstance(self.target, int) else self.target
        return f"{self.kind}:{target}{window}"


def _number(v, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
        raise MediumFaultError(f"medium fault {what} {str(v)[:40]!r}: expected a number")
    return float(v)


def _bounded(params: dict, key: str, lo, hi, name: str, integer: bool = False) -> None:
    if key not in params:
        return
    v = params[key]
    x = _number(v, key)
    if integer and x != int(x):
        raise MediumFaultError(f"{name}: {key}={v!r} is not an integer")
    if not lo <= x <= hi:
        raise MediumFaultError(f"{name}: {key}={v!r} outside {lo:g}..{hi:g}")


def _parse_id(target) -> int | None:
    if isinstance(target, int):
        return target
    s = str(target).strip()
    try:
        return int(s, 0) if s.lower().startswith("0x") or s.isdigit() else None
    except ValueError:
        return None


class _Active:
    """A fault resolved against IDs and nodes, with its running state."""

    __slots__ = ("fault", "kind", "ids", "node", "start_ns", "end_ns", "active", "frozen", "stale",
                 "delay_ns", "babble_id", "babble_period_ns", "babble_next_ns", "babble_dlc", "count",
                 "probability", "rng", "node_ids")

    def __init__(self, fault: MediumFault, name_to_id: dict, node_ids: dict, origin_ns: int = 0) -> None:
        kind = _ALIASES.get(str(fault.kind).lower())
        if kind is None:
            raise MediumFaultError(f"medium fault {fault}: unknown kind {fault.kind!r} "
                                   f"(expected one of {', '.join(sorted(set(_ALIASES.values())))})")
        fault.check()
        self.fault, self.kind = fault, kind
        self.ids: set[int] | None = None
        self.node: str | None = None          # upper case; matched against the sender's node name
        self.node_ids: frozenset[int] = frozenset()   # IDs the DBC says this node transmits
        can_id = _parse_id(fault.target)
        if can_id is not None:
            self.ids = {can_id}
        elif fault.target in name_to_id:
            self.ids = {int(name_to_id[fault.target])}
        else:
            self.node = str(fault.target).upper()
            self.node_ids = frozenset(node_ids.get(self.node, ()))
        if kind == "busoff" and self.node is None:
            raise MediumFaultError(f"medium fault {fault}: bus-off needs a node name as target")
        self.start_ns = int(round(fault.start_s * 1e9)) + origin_ns
        self.end_ns = None if fault.end_s is None or math.isinf(fault.end_s) else \
            int(round(fault.end_s * 1e9)) + origin_ns
        self.probability = float(fault.params.get("probability", 1.0))
        seed = fault.params.get("seed", zlib.crc32(str(fault).encode()))
        self.rng = random.Random(int(seed))
        self.active = False
        self.frozen: dict[int, int] = {}
        self.stale: dict[int, bytes] = {}
        prm = fault.params
        delay_s = prm["delay_s"] if "delay_s" in prm else (float(prm["ms"]) / 1000 if "ms" in prm
                                                           else prm.get("delay", 0.010))
        self.delay_ns = int(round(float(delay_s) * 1e9))
        self.babble_id = int(fault.params.get("id", min(self.ids) if self.ids else 0))
        self.babble_dlc = int(fault.params.get("dlc", 8))
        self.babble_period_ns = None
        self.babble_next_ns = self.start_ns
        self.count = 0

    def is_active(self, t_ns: int) -> bool:
        return self.start_ns <= t_ns and (self.end_ns is None or t_ns < self.end_ns)

    def matches(self, frame: BusFrame) -> bool:
        if self.ids is not None:
            return frame.can_id in self.ids
        return frame.can_id in self.node_ids or frame.sender_name.upper() == self.node


class FaultSet:
    """The medium's fault hook: :meth:`apply` per frame, :meth:`babble` per time window."""

    def __init__(self, faults=(), name_to_id: dict | None = None, node_ids: dict | None = None,
                 origin_ns: int = 0) -> None:
        """``name_to_id``: DBC message name -> CAN ID; ``node_ids``: DBC node name -> IDs it sends
        (a node target matches those IDs and frames from a client of that node name);
        ``origin_ns``: the bus time the faults' times count from (their ``str``/``to_dict`` keep
        the times as given)."""
        self.name_to_id = dict(name_to_id or {})
        nodes = {str(k).upper(): set(v) for k, v in (node_ids or {}).items()}
        faults = list(faults)
        if len(faults) > MAX_FAULTS:
            raise MediumFaultError(f"{len(faults)} medium faults: at most {MAX_FAULTS} at once")
        self.origin_ns = int(origin_ns)
        self._items = [_Active(MediumFault.from_obj(f), self.name_to_id, nodes, self.origin_ns) for f in faults]
        self._last_data: dict[int, bytes] = {}
        self.error_frames: dict[str, int] = {}

    def __bool__(self) -> bool:
        return bool(self._items)

    def set_origin(self, origin_ns: int) -> None:
        """Count the faults' times from ``origin_ns`` from now on (a better estimate of it)."""
        shift = int(origin_ns) - self.origin_ns
        self.origin_ns = int(origin_ns)
        for a in self._items:
            a.start_ns += shift
            a.babble_next_ns = max(a.babble_next_ns, a.start_ns) if a.count else a.start_ns
            if a.end_ns is not None:
                a.end_ns += shift

    @property
    def faults(self) -> list[MediumFault]:
        return [a.fault for a in self._items]

    def transitions(self, t_ns: int) -> list[tuple[MediumFault, str]]:
        """Faults that became active or inactive at or before ``t_ns`` since the last call."""
        out = []
        for a in self._items:
            now = a.is_active(t_ns)
            if now != a.active:
                a.active = now
                if now and a.kind == "stale":
                    a.stale = {i: self._last_data[i] for i in (a.ids or ()) if i in self._last_data}
                out.append((a.fault, "activated" if now else "deactivated"))
        return out

    def apply(self, frame: BusFrame, t_ns: int) -> list[tuple[BusFrame, int]]:
        """The frames (with queue times) that reach the bus instead of ``frame`` queued at ``t_ns``."""
        result = [(frame, t_ns)]
        for a in self._items:
            if not result:
                break
            f, t = result[0]
            if not a.matches(f) or not a.is_active(t):
                continue
            kind = a.kind
            if kind in ("drop", "corrupt") and a.probability < 1.0 and a.rng.random() >= a.probability:
                continue
            if kind == "drop":
                a.count += 1
                result = []
            elif kind == "busoff":
                a.count += 1
                node = str(a.fault.target)
                self.error_frames[node] = self.error_frames.get(node, 0) + 1
                result = []
            elif kind == "delay":
                a.count += 1
                result = [(f, t + a.delay_ns)]
            elif kind == "corrupt" and f.data and not f.flags & (F_RTR | F_ERR):
                a.count += 1
                result = [(f.replace(data=bytes([f.data[0] ^ 0xFF]) + f.data[1:]), t)]
            elif kind == "freeze" and len(f.data) >= 2:
                a.count += 1
                held = a.frozen.setdefault(f.can_id, f.data[1] & 0x0F)
                b1 = (f.data[1] & 0xF0) | held
                result = [(f.replace(data=f.data[:1] + bytes([b1]) + f.data[2:]), t)]
            elif kind == "stale":
                old = a.stale.get(f.can_id)
                if old is None:          # nothing seen before the fault: hold the first one
                    old = a.stale[f.can_id] = f.data
                a.count += 1
                result = [(f.replace(data=old, dlc=len(old) if not f.is_fd else f.dlc), t)]
        if not (frame.flags & F_ERR):
            self._last_data[frame.can_id] = frame.data
        return result

    def babble(self, t_from_ns: int, t_to_ns: int, frame_ns: int) -> list[tuple[BusFrame, int]]:
        """Babble frames queued in ``[t_from_ns, t_to_ns]``; ``frame_ns`` = one babble frame's duration."""
        out = []
        for a in self._items:
            if a.kind != "babble":
                continue
            if a.babble_period_ns is None:
                rate = a.fault.params.get("rate_hz")
                if rate:
                    # a babbling controller sends at most back to back: it has one frame in its
                    # mailbox, never a backlog that floods the bus after the fault has ended
                    a.babble_period_ns = max(1, int(round(1e9 / float(rate))), frame_ns)
                else:
                    a.babble_period_ns = frame_ns if frame_ns > 0 else int(1e9 / BABBLE_UNLIMITED_RATE_HZ)
            t = max(a.babble_next_ns, a.start_ns)
            if t < t_from_ns:           # catch up without flooding the past
                steps = (t_from_ns - t + a.babble_period_ns - 1) // a.babble_period_ns
                t += steps * a.babble_period_ns
            stop = t_to_ns if a.end_ns is None else min(t_to_ns, a.end_ns - 1)
            flags = F_EXT if a.babble_id > 0x7FF else 0
            sender = str(a.fault.target) if a.node else "babble"
            while t <= stop:
                a.count += 1
                out.append((BusFrame(a.babble_id, flags, a.babble_dlc, bytes(min(a.babble_dlc, 8)),
                                     sender=0xFFFF, sender_name=sender, seq=a.count), t))
                t += a.babble_period_ns
            a.babble_next_ns = t
        out.sort(key=lambda p: p[1])
        return out

    def has_babble(self) -> bool:
        return any(a.kind == "babble" for a in self._items)

    def counts(self) -> list[dict]:
        """Per fault: spec, whether active, frames affected."""
        return [{"fault": str(a.fault), "active": a.active, "frames": a.count, "spec": a.fault.to_dict()}
                for a in self._items]
