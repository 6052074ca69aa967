"""The diagnostic tables of ``ecu/data/uds.toml``: DIDs, DTCs, freeze frame, timing.

`load_uds_tables(path=None)` validates the file (one-line `UdsTableError` naming
the entry) and returns `UdsTables`; ``tables.for_node("MCU_F")`` gives the DIDs
and DTCs of one ECU. `DidSpec.encode` / `DidSpec.decode` turn a physical value
into the DID's bytes and back (raw = round(value / scale), saturated to the type).
Both the ECUs' servers and the tester (`hil_sim.diag`) read this file.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ecu.common.dtc import dtc_number
from hil_sim.core.config import parse_toml

DATA_PATH = Path(__file__).resolve().parents[2] / "data" / "uds.toml"
NODES = ("VCU", "MCU_F", "MCU_R")
_INT_TYPES = {"u8": (1, False), "u16": (2, False), "s16": (2, True), "u32": (4, False)}
_TYPES = tuple(_INT_TYPES) + ("ascii", "bytes")


class UdsTableError(ValueError):
    """The diagnostic table file is invalid (one-line message)."""


@dataclass(frozen=True)
class DidSpec:
    id: int
    name: str
    type: str
    source: str = ""
    length: int = 0
    scale: float = 1.0
    unit: str = ""
    write: bool = False
    min: float | None = None
    max: float | None = None
    nodes: tuple[str, ...] = NODES
    description: str = ""
    field: str = ""                  # snapshot DIDs: the freeze-frame key

    @property
    def size(self) -> int:
        return _INT_TYPES[self.type][0] if self.type in _INT_TYPES else self.length

    def encode(self, value) -> bytes:
        """Physical value -> the DID's bytes."""
        if self.type == "ascii":
            text = str(value if value is not None else "").encode("ascii", "replace")[: self.length]
            return text.ljust(self.length, b" ")
        if self.type == "bytes":
            raw = bytes(value or b"")[: self.length]
            return raw.ljust(self.length, b"\x00")
        n, signed = _INT_TYPES[self.type]
        try:
            v = float(value)
        except (TypeError, ValueError):
            v = 0.0
        if not math.isfinite(v):
            v = 0.0
        raw = int(round(v / self.scale))
        lo, hi = (-(1 << (8 * n - 1)), (1 << (8 * n - 1)) - 1) if signed else (0, (1 << (8 * n)) - 1)
        return max(lo, min(hi, raw)).to_bytes(n, "big", signed=signed)

    def decode(self, data: bytes):
        """The DID's bytes -> physical value (str for ascii, bytes for bytes)."""
        if self.type == "ascii":
            return bytes(data).decode("ascii", "replace").rstrip(" ")
        if self.type == "bytes":
            return bytes(data)
        n, signed = _INT_TYPES[self.type]
        raw = int.from_bytes(bytes(data[:n]), "big", signed=signed)
        return raw if self.scale == 1.0 else raw * self.scale

    def in_range(self, value: float) -> bool:
        return (self.min is None or value >= self.min) and (self.max is None or value <= self.max)


@dataclass(frozen=True)
class DtcSpec:
    code: str
    description: str
    nodes: tuple[str, ...]

    @property
    def number(self) -> int:
        return dtc_number(self.code)


@dataclass(frozen=True)
class NodeInfo:
    name: str
    part_number: str
    serial: str
    snapshot_speed: str
    snapshot_mode: str


@dataclass(frozen=True)
class UdsTables:
    path: Path
    timing: dict
    isotp: dict
    aging_cycles: int
    vin: str
    nodes: dict[str, NodeInfo]
    dids: tuple[DidSpec, ...]
    snapshot_dids: tuple[DidSpec, ...]
    extended_data: tuple[dict, ...]
    dtcs: tuple[DtcSpec, ...]
    _by_node: dict = field(default_factory=dict, compare=False, repr=False)

    def dids_of(self, node: str) -> dict[int, DidSpec]:
        return {d.id: d for d in self.dids if node in d.nodes}

    def dtcs_of(self, node: str) -> dict[str, DtcSpec]:
        return {d.code: d for d in self.dtcs if node in d.nodes}

    def dtc(self, code: str) -> DtcSpec | None:
        return next((d for d in self.dtcs if d.code == code), None)

    def did(self, did_id: int) -> DidSpec | None:
        return next((d for d in self.dids + self.snapshot_dids if d.id == did_id), None)


def _int(table: dict, key: str, where: str, lo: int = 0, hi: int = 1 << 32) -> int:
    v = table.get(key)
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
        raise UdsTableError(f"{where}: '{key}' = {v!r}, expected an integer in [{lo}, {hi}]")
    return v


def _did(entry: dict, where: str, snapshot: bool = False) -> DidSpec:
    known = {"id", "name", "type", "source", "length", "scale", "unit", "write", "min", "max", "nodes",
             "description", "field"}
    unknown = sorted(set(entry) - known)
    if unknown:
        raise UdsTableError(f"{where}: unknown key(s) {', '.join(unknown)}")
    did_id = _int(entry, "id", where, 0, 0xFFFF)
    where = f"{where} (0x{did_id:04X})"
    tp = entry.get("type")
    if tp not in _TYPES:
        raise UdsTableError(f"{where}: type {tp!r}, expected one of {', '.join(_TYPES)}")
    length = _int(entry, "length", where, 1, 64) if tp in ("ascii", "bytes") else 0
    scale = float(entry.get("scale", 1.0))
    if not scale > 0:
        raise UdsTableError(f"{where}: scale {scale} must be > 0")
    nodes = tuple(entry.get("nodes", NODES))
    bad = [n for n in nodes if n not in NODES]
    if bad:
        raise UdsTableError(f"{where}: unknown node(s) {', '.join(bad)}; expected {', '.join(NODES)}")
    source = str(entry.get("source", ""))
    if not snapshot and not source:
        raise UdsTableError(f"{where}: no 'source'")
    write = bool(entry.get("write", False))
    if write and not source.startswith("cal."):
        raise UdsTableError(f"{where}: only cal.<section>.<field> DIDs can be written")
    if snapshot and not entry.get("field"):
        raise UdsTableError(f"{where}: a snapshot DID needs 'field'")
    return DidSpec(id=did_id, name=str(entry.get("name", "")), type=tp, source=source, length=length,
                   scale=scale, unit=str(entry.get("unit", "")), write=write,
                   min=None if entry.get("min") is None else float(entry["min"]),
                   max=None if entry.get("max") is None else float(entry["max"]), nodes=nodes,
                   description=str(entry.get("description", "")), field=str(entry.get("field", "")))


def load_uds_tables(path: str | Path | None = None) -> UdsTables:
    p = Path(path) if path is not None else DATA_PATH
    try:
        with open(p, "rb") as fh:
            data = parse_toml(fh.read())      # tomllib.load, parsed once per process for the same bytes
    except FileNotFoundError:
        raise UdsTableError(f"{p}: diagnostic table file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise UdsTableError(f"{p}: not valid TOML ({exc})") from None
    timing = dict(data.get("timing", {}))
    for key in ("p2_server_ms", "p2_star_server_ms", "s3_server_ms", "task_period_ms", "nvm_erase_ms",
                "max_dids_per_request"):
        _int(timing, key, f"{p} [timing]", 0, 1 << 20)
    timing["write_max_speed_m_s"] = float(timing.get("write_max_speed_m_s", 0.5))
    isotp = dict(data.get("isotp", {}))
    for key in ("padding", "max_request_bytes", "n_bs_ms", "n_cr_ms"):
        _int(isotp, key, f"{p} [isotp]", 0, 4095 if key == "max_request_bytes" else 1 << 20)
    aging = _int(data.get("aging", {}), "cycles", f"{p} [aging]", 1, 255)
    vin = str(data.get("identification", {}).get("vin", ""))
    if len(vin) != 17 or not vin.isascii():
        raise UdsTableError(f"{p} [identification]: vin {vin!r} must be 17 ASCII characters")
    nodes = {}
    for name in NODES:
        t = data.get("node", {}).get(name)
        if not isinstance(t, dict):
            raise UdsTableError(f"{p}: missing [node.{name}]")
        nodes[name] = NodeInfo(name, str(t.get("part_number", "")), str(t.get("serial", "")),
                               str(t.get("snapshot_speed", "")), str(t.get("snapshot_mode", "")))
    dids = tuple(_did(e, f"{p} [[did]] #{i + 1}") for i, e in enumerate(data.get("did", [])))
    snaps = tuple(_did(e, f"{p} [[snapshot_did]] #{i + 1}", snapshot=True)
                  for i, e in enumerate(data.get("snapshot_did", [])))
    seen: dict[tuple[int, str], str] = {}
    for d in dids + snaps:
        for n in d.nodes:
            if (d.id, n) in seen:
                raise UdsTableError(f"{p}: DID 0x{d.id:04X} defined twice for {n}")
            seen[(d.id, n)] = d.name
    dtcs = []
    for i, e in enumerate(data.get("dtc", [])):
        where = f"{p} [[dtc]] #{i + 1}"
        code = str(e.get("code", ""))
        try:
            dtc_number(code)
        except ValueError as exc:
            raise UdsTableError(f"{where}: {exc}") from None
        nd = tuple(e.get("nodes", ()))
        if not nd or any(n not in NODES for n in nd):
            raise UdsTableError(f"{where} ({code}): nodes {list(nd)!r}, expected some of {', '.join(NODES)}")
        dtcs.append(DtcSpec(code, str(e.get("description", "")), nd))
    if len({d.code for d in dtcs}) != len(dtcs):
        raise UdsTableError(f"{p}: a DTC code is listed twice")
    ext = tuple({"record": _int(e, "record", f"{p} [[extended_data]]", 1, 0xEF),
                 "name": str(e.get("name", "")), "description": str(e.get("description", ""))}
                for e in data.get("extended_data", []))
    return UdsTables(p, timing, isotp, aging, vin, nodes, dids, snaps, ext, tuple(dtcs))
