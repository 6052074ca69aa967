"""One ECU's diagnostics: its UDS server and ISO-TP link in its own task schedule.

`attach_uds(rt, wiring, calibration=..., nvm=...)` (called by the ECU mains after
the process wiring) does four things:

1. fault memory: the node's DTCs of ``ecu/data/uds.toml`` are defined, the
   NVM content is loaded and a new operation cycle starts (aging, pendingDTC);
   every later change is written through to the NVM (`ecu.common.nvm`);
2. the runtime hands the frames of ``UDS_<node>_Req`` and ``UDS_Func_Req`` to
   the ISO-TP link instead of RX supervision (`Runtime.listen`);
3. a task ``uds`` every ``task_period_ms`` (10 ms: the control task's releases,
   so the virtual clock gets no extra tick and the control task keeps its
   timing; it runs after control and status in the same tick): ISO-TP in,
   `UdsServer.handle` / `poll`, ISO-TP out;
4. ECUReset: after the positive response has left, the runtime stops with
   reason ``"ecu_reset"`` and `ecu.common.process.run_ecu` builds the ECU anew
   (a power cycle: controller, RX/TX layers, modes; fault memory from the NVM).

The live-data DIDs read the control step's latest outputs (``out.<field>``) and
inputs (``in.<field>``) from the wiring; ``cal.<section>.<field>`` DIDs read the
calibration in effect, or a value written with 0x2E (kept in the NVM section
``calibration`` and applied at the next reset by `apply_calibration_overrides`).
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging

import can
import msgspec

from ecu.common.uds.server import UdsServer
from ecu.common.uds.tables import load_uds_tables
from ecu.common.uds.transport import IsoTpLink
from hil_sim.core.config import replace as config_replace
from hil_sim.core.config import to_builtins

log = logging.getLogger("ecu.uds")
RESET_REASON = "ecu_reset"
FUNCTIONAL_MESSAGE = "UDS_Func_Req"


@functools.lru_cache(maxsize=1)
def software_version() -> str:
    """The package's version (read from its installed metadata once per process: ~15 ms a read)."""
    try:
        from importlib.metadata import version

        return version("eawd-hil-sim")
    except Exception:  # noqa: BLE001 - not installed (source tree): still a version string
        return "0.0.0+src"


def _is_struct(obj) -> bool:
    return isinstance(obj, msgspec.Struct)


def _field_names(obj) -> set[str]:
    if _is_struct(obj):
        return set(obj.__struct_fields__)
    return {f.name for f in dataclasses.fields(obj)} if dataclasses.is_dataclass(obj) else set()


def _replace(obj, **changes):
    return config_replace(obj, **changes) if _is_struct(obj) else dataclasses.replace(obj, **changes)


def calibration_hash(calibration) -> bytes:
    """SHA-256 of the calibration's values (canonical JSON; the file path left out)."""
    if _is_struct(calibration):
        d = to_builtins(calibration)
    elif dataclasses.is_dataclass(calibration):
        d = dataclasses.asdict(calibration)
    else:
        d = dict(calibration or {})
    d.pop("source", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).digest()


def _cal_value(calibration, path: str):
    obj = calibration
    for part in path.split("."):
        obj = getattr(obj, part, None)
    return obj


def apply_calibration_overrides(calibration, overrides: dict | None):
    """The calibration with the 0x2E-written values (``{"pedal.max_force_n": 9000.0}``)."""
    for path, value in sorted((overrides or {}).items()):
        section, _, name = path.partition(".")
        sub = getattr(calibration, section, None)
        if sub is None or name not in _field_names(sub):
            log.warning("NVM calibration value %s is not in the calibration; ignored", path)
            continue
        try:
            calibration = _replace(calibration, **{section: _replace(sub, **{name: value})})
        except (ValueError, TypeError) as exc:       # the config's own range checks refuse it
            log.warning("NVM calibration value %s = %r refused (%s); ignored", path, value, exc)
    return calibration


def diag_ids(db, node: str) -> tuple[int, int, int]:
    """(physical request, response, functional request) CAN IDs of ``node`` from the DBC."""
    return (db.get_message_by_name(f"UDS_{node}_Req").frame_id,
            db.get_message_by_name(f"UDS_{node}_Resp").frame_id,
            db.get_message_by_name(FUNCTIONAL_MESSAGE).frame_id)


class UdsNode:
    def __init__(self, rt, wiring, *, calibration, nvm, tables=None) -> None:
        self.rt = rt
        self.wiring = wiring
        self.node = rt.node
        self.tables = tables if tables is not None else load_uds_tables()
        self.info = self.tables.nodes[self.node]
        self.nvm = nvm
        self.calibration = calibration
        self.cal_hash = calibration_hash(calibration)[:8]
        self.version = software_version()
        self.reset_requested = False
        req_id, resp_id, func_id = diag_ids(rt.db, self.node)
        iso = self.tables.isotp
        self.link = IsoTpLink(req_id, resp_id, self._send_frame, rt.now_s, padding=iso["padding"],
                              max_request_bytes=iso["max_request_bytes"], n_bs_ms=iso["n_bs_ms"],
                              n_cr_ms=iso["n_cr_ms"])
        self._functional: list[bytes] = []
        self._setup_fault_memory()
        self.server = UdsServer(self.node, self.tables, rt.dtc, read_did=self.read_did,
                                write_did=self.write_did, vehicle_speed=self.vehicle_speed,
                                on_reset=self._request_reset, comm_control=rt.set_communication)
        rt.listen(req_id, self._on_physical)
        rt.listen(func_id, self._on_functional)
        rt.every(self.tables.timing["task_period_ms"] / 1000.0, self.task, name="uds")

    # -- fault memory ---------------------------------------------------------------------
    def _setup_fault_memory(self) -> None:
        fm = self.rt.dtc
        for spec in self.tables.dtcs_of(self.node).values():
            if fm.get(spec.code) is None:
                fm.define(spec.code, spec.description)
        fm.aging_cycles = self.tables.aging_cycles
        fm.snapshot_fn = self._snapshot
        fm.load(self.nvm.get("dtcs"))
        fm.store = self.nvm
        self.nvm.put("operation_cycles", int(self.nvm.get("operation_cycles", 0) or 0) + 1)
        fm.start_operation_cycle()

    def _source(self, source: str):
        kind, _, rest = source.partition(".")
        if kind == "out":
            return getattr(self.wiring.last_out, rest, 0.0)
        if kind == "in":
            inp = self.wiring.last_inputs
            return getattr(inp, rest, 0.0) if inp is not None else 0.0
        raise KeyError(source)

    def _snapshot(self) -> dict:
        return {"speed_m_s": float(self._source(self.info.snapshot_speed)),
                "mode": int(self._source(self.info.snapshot_mode))}

    def vehicle_speed(self) -> float:
        return float(self._source(self.info.snapshot_speed))

    # -- DIDs ---------------------------------------------------------------------------------
    def read_did(self, spec):
        src = spec.source
        if src == "software_version":
            return self.version
        if src == "calibration_hash":
            return self.cal_hash
        kind, _, rest = src.partition(".")
        if kind == "ident":
            return self.tables.vin if rest == "vin" else getattr(self.info, rest)
        if kind == "cal":
            written = self.nvm.get("calibration") or {}
            return written.get(rest, _cal_value(self.calibration, rest))
        return self._source(src)

    def write_did(self, spec, value) -> None:
        path = spec.source.partition(".")[2]
        written = dict(self.nvm.get("calibration") or {})
        written[path] = float(value)
        self.nvm.put("calibration", written)
        self.rt.event("uds_write", did=f"0x{spec.id:04X}", name=spec.name, value=float(value))

    # -- frames and the task ---------------------------------------------------------------
    def _send_frame(self, msg: can.Message) -> None:
        self.rt.bus.send(msg)

    def _on_physical(self, msg: can.Message, t_s: float) -> None:
        self.link.on_frame(msg)

    def _on_functional(self, msg: can.Message, t_s: float) -> None:
        req = self.link.functional_request(msg)
        if req is not None:
            self._functional.append(req)

    def _request_reset(self) -> None:
        self.reset_requested = True

    def task(self, now_s: float) -> None:
        server, link = self.server, self.link
        for req in link.process():
            self._respond(server.handle(req, now_s, functional=False))
        while self._functional:
            self._respond(server.handle(self._functional.pop(0), now_s, functional=True))
        for resp in server.poll(now_s):
            self._respond(resp)
        link.process()
        if self.reset_requested and not link.busy:
            self.rt.event("ecu_reset", reason="UDS ECUReset")
            self.rt.stop(RESET_REASON)

    def _respond(self, response: bytes | None) -> None:
        if response:
            self.link.send(response)


def attach_uds(rt, wiring, *, calibration, nvm, tables=None) -> UdsNode:
    return UdsNode(rt, wiring, calibration=calibration, nvm=nvm, tables=tables)
