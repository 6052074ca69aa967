"""Fault specifications: ``KIND:TARGET[@START[-END]][,param=value...]``.

Examples::

    drop:VCU_AxleReq_F@2.0-2.5        # the bus drops that message in the window
    delay:IMU_Data@1.0-4.0,ms=15      # deliver 15 ms late
    corrupt:MCU_R_InvCmd@3.0-3.2      # flip the E2E CRC byte
    freeze:SAS_Data@2.0               # alive counter stops (frames repeat the counter)
    stale:ESC_WheelSpeeds_F@2.0-3.0   # the last payload is repeated
    babble:0x000@2.0-2.2,rate_hz=8000 # a node floods a high-priority ID
    busoff:MCU_F@3.0                  # the node's frames no longer reach the bus
    kill:mcu-rear@3.0                 # process faults (bench supervisor)
    pause:vcu@2.0-2.3  restart:mcu-front@4.0
    stuck:yaw_rate@3.0  bias:ay@2.0,value=0.5  noise:wheel_speed_fl@1.0,std=0.3
    derate:INV_R@2.0,factor=0.5  trip:INV_F@3.0   # plant (sensor and motor) faults

Times are simulation seconds; no END means until the end of the run. One module
owns the grammar; the bus server, the supervisor and the plant each apply the
kinds that are theirs (`FaultSpec.domain`).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

MEDIUM_KINDS = ("drop", "delay", "corrupt", "freeze", "stale", "babble", "busoff")
PROCESS_KINDS = ("kill", "pause", "restart")
SENSOR_KINDS = ("stuck", "bias", "noise")
MOTOR_KINDS = ("derate", "trip")
ALL_KINDS = MEDIUM_KINDS + PROCESS_KINDS + SENSOR_KINDS + MOTOR_KINDS

PROCESS_TARGETS = ("plant", "vcu", "mcu-front", "mcu-rear")
SENSOR_TARGETS = ("ax", "ay", "yaw_rate", "steering_wheel_angle", "pedal",
                  "wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")
MOTOR_TARGETS = ("INV_F", "INV_R")
NODE_TARGETS = ("VCU", "MCU_F", "MCU_R", "IMU", "ESC", "SAS", "APP", "INV_F", "INV_R")

# Parameters each kind takes, with defaults.
KIND_PARAMS: dict[str, dict[str, float]] = {
    "drop": {"probability": 1.0},
    "delay": {"ms": 10.0},
    "corrupt": {"probability": 1.0},
    "freeze": {},
    "stale": {},
    "babble": {"rate_hz": 10000.0, "dlc": 8},
    "busoff": {},
    "kill": {},
    "pause": {},
    "restart": {},
    "stuck": {},
    "bias": {"value": 0.0},
    "noise": {"std": 0.0},
    "derate": {"factor": 0.5},
    "trip": {},
}

# Upper bounds (documented in the README); the bus server checks medium faults against them too.
MAX_FAULT_TIME_S = 1e6           # START/END: the bus's time range
MAX_DELAY_MS = 60_000.0          # delay
MAX_BABBLE_RATE_HZ = 100_000.0   # babble rate_hz
MAX_BABBLE_DLC = 8               # babble dlc: a classic data frame of 0..8 bytes

_SPEC_RE = re.compile(
    r"^(?P<kind>[a-z]+):(?P<target>[A-Za-z0-9_\-]+)"
    r"(?:@(?P<start>[0-9.eE+]+)(?:-(?P<end>[0-9.eE+]+))?)?"
    r"(?P<params>(?:,[A-Za-z_]+=[^,]+)*)$")

GRAMMAR = "KIND:TARGET[@START[-END]][,param=value...]"


class FaultError(ValueError):
    """A fault spec that cannot be understood; the message is one line."""


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    target: str
    start_s: float = 0.0
    end_s: float = math.inf
    params: dict = field(default_factory=dict)
    text: str = ""

    @property
    def domain(self) -> str:
        """Who applies it: ``medium`` (bus server), ``process`` (supervisor), ``plant``."""
        if self.kind in MEDIUM_KINDS:
            return "medium"
        if self.kind in PROCESS_KINDS:
            return "process"
        return "plant"

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def to_dict(self) -> dict:
        return {"kind": self.kind, "target": self.target, "start_s": self.start_s,
                "end_s": None if math.isinf(self.end_s) else self.end_s,
                "params": dict(self.params), "spec": self.text or self.format()}

    @classmethod
    def from_dict(cls, d: dict) -> "FaultSpec":
        end = d.get("end_s")
        return cls(d["kind"], d["target"], float(d.get("start_s", 0.0)),
                   math.inf if end is None else float(end), dict(d.get("params", {})),
                   d.get("spec", ""))

    def to_medium(self) -> dict:
        """The bus server's form of a medium fault (``hil_sim.bus.medium_faults.MediumFault``)."""
        params = dict(self.params)
        if self.kind == "delay":
            params = {"delay_s": params.pop("ms", 10.0) / 1000.0, **params}
        if self.kind == "babble":
            params.setdefault("id", int(self.target, 16))
        target = self.target
        if self.kind != "babble" and target.lower().startswith("0x"):
            target = int(target, 16)
        return {"kind": self.kind, "target": "BABBLER" if self.kind == "babble" else target,
                "start_s": self.start_s, "end_s": None if math.isinf(self.end_s) else self.end_s,
                "params": params}

    def format(self) -> str:
        s = f"{self.kind}:{self.target}"
        if self.start_s or not math.isinf(self.end_s):
            s += f"@{self.start_s:g}"
            if not math.isinf(self.end_s):
                s += f"-{self.end_s:g}"
        for k, v in self.params.items():
            s += f",{k}={v:g}" if isinstance(v, (int, float)) else f",{k}={v}"
        return s

    @classmethod
    def parse(cls, text: str, message_names: tuple[str, ...] | None = None) -> "FaultSpec":
        """Parse and validate one spec; `message_names` (from the DBC) checks medium targets."""
        raw = text.strip()
        m = _SPEC_RE.match(raw)
        if not m:
            raise FaultError(f"fault spec {raw!r}: expected {GRAMMAR}, e.g. drop:VCU_AxleReq_F@2.0-2.5")
        kind, target = m["kind"], m["target"]
        if kind not in ALL_KINDS:
            raise FaultError(f"fault spec {raw!r}: unknown kind {kind!r}; expected one of {', '.join(ALL_KINDS)}")
        try:
            start = float(m["start"]) if m["start"] else 0.0
            end = float(m["end"]) if m["end"] else math.inf
        except ValueError:
            raise FaultError(f"fault spec {raw!r}: START and END must be seconds, e.g. @2.0-2.5") from None
        if start > MAX_FAULT_TIME_S or (end > MAX_FAULT_TIME_S and not math.isinf(end)):
            raise FaultError(f"fault spec {raw!r}: START and END must be at most {MAX_FAULT_TIME_S:g} s")
        if end <= start:
            raise FaultError(f"fault spec {raw!r}: END ({end:g} s) must be after START ({start:g} s)")
        params: dict = {}
        allowed = KIND_PARAMS[kind]
        for item in filter(None, (m["params"] or "").split(",")):
            key, value = item.split("=", 1)
            if key not in allowed:
                raise FaultError(f"fault spec {raw!r}: {kind} takes no parameter {key!r}"
                                 + (f"; expected {', '.join(allowed)}" if allowed else ""))
            try:
                params[key] = float(value)
            except ValueError:
                raise FaultError(f"fault spec {raw!r}: parameter {key}={value!r} is not a number") from None
            if not math.isfinite(params[key]):
                raise FaultError(f"fault spec {raw!r}: parameter {key}={value!r} is not a finite number")
        _check_target(raw, kind, target, message_names)
        if kind in ("drop", "corrupt") and not 0.0 < params.get("probability", 1.0) <= 1.0:
            raise FaultError(f"fault spec {raw!r}: probability must be in (0, 1]")
        if kind == "delay" and not 0 < params.get("ms", 10.0) <= MAX_DELAY_MS:
            raise FaultError(f"fault spec {raw!r}: ms must be > 0 and at most {MAX_DELAY_MS:g}")
        if kind == "babble" and not 0 < params.get("rate_hz", 1.0) <= MAX_BABBLE_RATE_HZ:
            raise FaultError(f"fault spec {raw!r}: rate_hz must be in (0, {MAX_BABBLE_RATE_HZ:g}]")
        if kind == "babble" and "dlc" in params:
            if params["dlc"] != int(params["dlc"]) or not 0 <= params["dlc"] <= MAX_BABBLE_DLC:
                raise FaultError(f"fault spec {raw!r}: dlc must be an integer 0..{MAX_BABBLE_DLC}")
            params["dlc"] = int(params["dlc"])
        if kind == "derate" and not 0.0 <= params.get("factor", 0.5) <= 1.0:
            raise FaultError(f"fault spec {raw!r}: factor must be in [0, 1]")
        full = {**allowed, **params}
        return cls(kind, target, start, end, full, raw)


def _check_target(raw: str, kind: str, target: str, message_names) -> None:
    if kind in PROCESS_KINDS:
        ok, expected = target in PROCESS_TARGETS, ", ".join(PROCESS_TARGETS)
    elif kind in SENSOR_KINDS:
        ok, expected = target in SENSOR_TARGETS, ", ".join(SENSOR_TARGETS)
    elif kind in MOTOR_KINDS:
        ok, expected = target in MOTOR_TARGETS, ", ".join(MOTOR_TARGETS)
    elif kind == "busoff":
        ok, expected = target in NODE_TARGETS, "a DBC node: " + ", ".join(NODE_TARGETS)
    elif kind == "babble":
        ok, expected = _is_can_id(target), "a CAN ID such as 0x000"
    else:
        ok = _is_can_id(target) or message_names is None or target in message_names
        expected = "a DBC message name or a CAN ID (0x...)"
    if not ok:
        raise FaultError(f"fault spec {raw!r}: target {target!r} is not valid for {kind}; expected {expected}")


def _is_can_id(text: str) -> bool:
    try:
        value = int(text, 16) if text.lower().startswith("0x") else None
    except ValueError:
        return False
    return value is not None and 0 <= value <= 0x1FFFFFFF


def parse_faults(specs, message_names=None) -> list[FaultSpec]:
    return [FaultSpec.parse(s, message_names) for s in specs or []]
