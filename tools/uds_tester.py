"""A UDS tester (udsoncan + can-isotp) for the bench's ECUs, over any python-can interface.

    from tools.uds_tester import Tester, read_dtcs

    with Tester("mcu-front", channel="eawd0") as t:           # interface hilsim by default
        t.session("extended")
        print(t.read_dids([0xF190, 0xF189]))                  # {0xF190: 'WEAWD...', ...}
        for d in t.read_dtcs(mask=0x08):                      # confirmed DTCs
            print(d["code"], d["status_names"], d["first_s"])
        t.clear_dtcs()                                        # group 0xFFFFFF

    read_dtcs("eawd0", "mcu-front")                           # one call: the DTCs of a run

The tester is no clocked participant: on a virtual-clock bench its frames are
queued at the tick the bus server has open and reach the ECU at its next task
run, whose response follows within the ECU's P2server (50 ms of simulation
time). Its own waits are wall time (``timeout_s``, P2client; server timing from
0x10 is not used, since simulation time and wall time differ), so a bench that
has stopped or an ECU that does not answer raises `NoResponse` after
``timeout_s``, never hangs. DIDs, snapshot DIDs and DTC descriptions come from
``ecu/data/uds.toml``, the tables the ECUs use.
"""
from __future__ import annotations

import itertools
import logging
import os
import time

import can
import isotp
import udsoncan
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection
from udsoncan.exceptions import NegativeResponseException, TimeoutException

from ecu.common.dtc import STATUS_AVAILABILITY_MASK, dtc_code, dtc_number, status_names
from ecu.common.uds.tables import load_uds_tables

ECUS = {"vcu": "VCU", "mcu-front": "MCU_F", "mcu-rear": "MCU_R"}
SESSIONS = {"default": 0x01, "extended": 0x03}
FAILED_MASK = 0x2F        # testFailed | ThisOperationCycle | pending | confirmed | SinceLastClear
PADDING = 0xAA


# udsoncan logs every timeout and negative response as an error; the tester raises instead
# (a NullHandler keeps logging's last-resort handler from printing them on stderr)
for _name in ("UdsClient", "Connection", "isotp"):
    logging.getLogger(_name).addHandler(logging.NullHandler())


class TesterError(Exception):
    """A diagnostic request failed (one-line message)."""

    __test__ = False          # not a pytest test class


class NoResponse(TesterError):
    """The ECU did not answer within the timeout."""


class Negative(TesterError):
    """The ECU answered with a negative response."""

    def __init__(self, service: int, code: int, name: str) -> None:
        super().__init__(f"negative response 7F {service:02X} {code:02X} ({name})")
        self.service, self.code, self.name = service, code, name


def _ids(db, node: str) -> tuple[int, int]:
    return (db.get_message_by_name(f"UDS_{node}_Req").frame_id,
            db.get_message_by_name(f"UDS_{node}_Resp").frame_id)


def ecu_node(ecu: str) -> str:
    """``vcu``/``mcu-front``/``mcu-rear`` (or a DBC node name) -> the DBC node name."""
    if ecu in ECUS:
        return ECUS[ecu]
    if ecu in ECUS.values():
        return ecu
    raise TesterError(f"ECU {ecu!r}: expected one of {', '.join(ECUS)}")


class _Codec(udsoncan.DidCodec):
    def __init__(self, spec) -> None:
        self.spec = spec

    def encode(self, value) -> bytes:
        return self.spec.encode(value)

    def decode(self, payload: bytes):
        return self.spec.decode(payload)

    def __len__(self) -> int:
        return self.spec.size


_INSTANCES = itertools.count(1)


def open_bus(interface: str = "hilsim", channel: str = "eawd0", **kwargs) -> can.BusABC:
    """A python-can bus for the tester (hilsim: a plain, non-clocked client; node names are
    unique on a channel, so each tester is TESTER-<pid>-<n>)."""
    if interface == "hilsim":
        kwargs.setdefault("node", f"TESTER-{os.getpid()}-{next(_INSTANCES)}")
    return can.Bus(interface=interface, channel=channel, **kwargs)


class Tester:
    """udsoncan client of one ECU. ``bus``: an open python-can bus (shared, not closed here),
    else one is opened on ``interface``/``channel`` and closed by `close`."""

    __test__ = False          # not a pytest test class

    def __init__(self, ecu: str, *, interface: str = "hilsim", channel: str = "eawd0", bus=None,
                 timeout_s: float = 1.0, tables=None, db=None, bus_kwargs: dict | None = None) -> None:
        from hil_sim.core.dbc import load_dbc

        self.node = ecu_node(ecu)
        self.tables = tables if tables is not None else load_uds_tables()
        self.db = db if db is not None else load_dbc()
        self.req_id, self.resp_id = _ids(self.db, self.node)
        self.timeout_s = float(timeout_s)
        self._own_bus = bus is None
        try:
            kw = {"can_filters": [{"can_id": self.resp_id, "can_mask": 0x7FF, "extended": False}],
                  **(bus_kwargs or {})}
            self.bus = bus if bus is not None else open_bus(interface, channel, **kw)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise TesterError(f"cannot open bus {interface}:{channel}: {text}") from None
        address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=self.req_id, rxid=self.resp_id)
        params = {"stmin": 0, "blocksize": 0, "tx_padding": PADDING, "tx_data_length": 8,
                  "tx_data_min_length": 8, "rx_flowcontrol_timeout": int(self.timeout_s * 1000),
                  "rx_consecutive_frame_timeout": int(self.timeout_s * 1000)}
        self.stack = isotp.CanStack(self.bus, address=address, params=params)
        self.conn = PythonIsoTpConnection(self.stack)
        dids = {d.id: _Codec(d) for d in self.tables.dids if self.node in d.nodes}
        dids.update({d.id: _Codec(d) for d in self.tables.snapshot_dids})
        config = dict(udsoncan.configs.default_client_config)
        config.update({"data_identifiers": dids, "p2_timeout": self.timeout_s,
                       "request_timeout": self.timeout_s + 6.0, "p2_star_timeout": 6.0,
                       "use_server_timing": False, "extended_data_size": 1,
                       "exception_on_negative_response": True})
        self.client = Client(self.conn, config=config)
        try:
            self.client.open()
        except Exception:
            self.close()
            raise

    # -- lifecycle --------------------------------------------------------------------
    def close(self) -> None:
        try:
            self.client.close()
        except Exception:  # noqa: BLE001
            pass
        if self._own_bus:
            try:
                self.bus.shutdown()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self) -> "Tester":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _call(self, fn, *args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except TimeoutException:
            raise NoResponse(f"{self.node} (0x{self.req_id:03X}/0x{self.resp_id:03X}) did not answer "
                             f"within {self.timeout_s:g} s") from None
        except NegativeResponseException as exc:
            r = exc.response
            raise Negative(r.service.request_id(), r.code, r.code_name) from None

    # -- services ----------------------------------------------------------------------
    def session(self, name: str = "extended") -> dict:
        if name not in SESSIONS:
            raise TesterError(f"session {name!r}: expected one of {', '.join(SESSIONS)}")
        resp = self._call(self.client.change_session, SESSIONS[name])
        data = bytes(resp.data)
        p2 = int.from_bytes(data[1:3], "big") if len(data) >= 5 else None
        p2s = int.from_bytes(data[3:5], "big") * 10 if len(data) >= 5 else None
        return {"session": name, "p2_server_ms": p2, "p2_star_server_ms": p2s}

    def tester_present(self) -> None:
        self._call(self.client.tester_present)

    def read_dids(self, ids) -> dict[int, object]:
        ids = [int(i) for i in ids]
        resp = self._call(self.client.read_data_by_identifier, ids)
        return dict(resp.service_data.values)

    def write_did(self, did: int, value) -> None:
        self._call(self.client.write_data_by_identifier, int(did), value)

    def reset(self) -> None:
        self._call(self.client.ecu_reset, 0x01)

    def clear_dtcs(self, code: str | None = None) -> None:
        group = 0xFFFFFF if code is None else dtc_number(code)
        self._call(self.client.clear_dtc, group)

    def communication_control(self, control_type: int, communication_type: int = 0x01) -> None:
        self._call(self.client.communication_control, control_type, communication_type)

    def dtc_setting(self, on: bool) -> None:
        self._call(self.client.control_dtc_setting, 0x01 if on else 0x02)

    def dtc_count(self, mask: int = FAILED_MASK) -> int:
        resp = self._call(self.client.get_number_of_dtc_by_status_mask, mask)
        return int(resp.service_data.dtc_count)

    def _describe(self, number: int, status: int) -> dict:
        code = dtc_code(number)
        spec = self.tables.dtc(code)
        return {"code": code, "dtc": f"0x{number:06X}", "status": status,
                "status_names": status_names(status), "description": spec.description if spec else ""}

    def read_dtcs(self, mask: int = FAILED_MASK, details: bool = True) -> list[dict]:
        """DTCs whose status matches ``mask`` (0x19 0x02); with ``details`` also occurrence and
        aging counters (0x19 0x06) and first/last seen from the freeze frames (0x19 0x04)."""
        resp = self._call(self.client.get_dtc_by_status_mask, mask)
        out = []
        for d in resp.service_data.dtcs:
            row = self._describe(d.id, d.status.get_byte_as_int())
            if details:
                row.update(self.extended_data(row["code"]))
                snaps = self.snapshots(row["code"])
                row["first_s"] = snaps.get(1, {}).get("time_s")
                row["last_s"] = snaps.get(2, {}).get("time_s")
                row["snapshots"] = snaps
            out.append(row)
        return out

    def supported_dtcs(self) -> list[dict]:
        resp = self._call(self.client.get_supported_dtc)
        return [self._describe(d.id, d.status.get_byte_as_int()) for d in resp.service_data.dtcs]

    def extended_data(self, code: str) -> dict:
        resp = self._call(self.client.get_dtc_extended_data_by_dtc_number, dtc_number(code), 0xFF, 1)
        out = {"occurrences": None, "aging": None}
        for d in resp.service_data.dtcs:
            for rec in d.extended_data:
                if rec.record_number == 0x01:
                    out["occurrences"] = rec.raw_data[0]
                elif rec.record_number == 0x02:
                    out["aging"] = rec.raw_data[0]
        return out

    def snapshots(self, code: str) -> dict[int, dict]:
        """Freeze frames of ``code``: record number (1 first, 2 latest occurrence) ->
        {"time_s", "speed_m_s", "mode"} (empty when the DTC has not occurred)."""
        resp = self._call(self.client.get_dtc_snapshot_by_dtc_number, dtc_number(code), 0xFF)
        keys = {0xDD00: "time_s", 0xDD01: "speed_m_s", 0xDD02: "mode"}
        out: dict[int, dict] = {}
        for d in resp.service_data.dtcs:
            for snap in d.snapshots:
                out.setdefault(snap.record_number, {})[keys.get(snap.did, f"0x{snap.did:04X}")] = snap.data
        return out

    def raw(self, request: bytes) -> bytes:
        """Send raw request bytes and return the raw response (no exception on negatives;
        a 0x78 responsePending is waited through)."""
        self.conn.empty_rxqueue()
        self.conn.send(bytes(request))
        deadline = time.monotonic() + self.timeout_s
        while True:
            try:
                data = self.conn.wait_frame(timeout=max(0.01, deadline - time.monotonic()), exception=True)
            except TimeoutException:
                raise NoResponse(f"{self.node} did not answer within {self.timeout_s:g} s") from None
            if data and len(data) >= 3 and data[0] == 0x7F and data[2] == 0x78:
                deadline = time.monotonic() + 6.0
                continue
            return bytes(data)


def scan(*, interface: str = "hilsim", channel: str = "eawd0", bus=None, timeout_s: float = 1.0,
         db=None) -> list[dict]:
    """Functional TesterPresent (0x7DF): the ECUs that answer within ``timeout_s``, each as
    {"node", "request_id", "response_id"}."""
    from hil_sim.core.dbc import load_dbc

    db = db if db is not None else load_dbc()
    func = db.get_message_by_name("UDS_Func_Req").frame_id
    responders = {}
    for node in ECUS.values():
        req, resp = _ids(db, node)
        responders[resp] = (node, req)
    own = bus is None
    try:
        bus = bus if bus is not None else open_bus(interface, channel)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise TesterError(f"cannot open bus {interface}:{channel}: {text}") from None
    found: dict[int, dict] = {}
    try:
        bus.send(can.Message(arbitration_id=func, is_extended_id=False,
                             data=bytes((0x02, 0x3E, 0x00)) + bytes([PADDING] * 5)))
        deadline = time.monotonic() + timeout_s
        while len(found) < len(responders):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            msg = bus.recv(remaining)
            if msg is None or msg.arbitration_id not in responders or len(msg.data) < 3:
                continue
            if msg.data[0] == 0x02 and msg.data[1] == 0x7E:
                node, req = responders[msg.arbitration_id]
                found[msg.arbitration_id] = {"node": node, "request_id": req,
                                             "response_id": msg.arbitration_id}
    finally:
        if own:
            bus.shutdown()
    return [found[k] for k in sorted(found)]


def read_dtcs(channel: str = "eawd0", ecu: str = "mcu-front", *, mask: int = FAILED_MASK,
              interface: str = "hilsim", timeout_s: float = 1.0) -> list[dict]:
    """The DTCs of a running bench's ECU through UDS (see `Tester.read_dtcs`)."""
    with Tester(ecu, interface=interface, channel=channel, timeout_s=timeout_s) as t:
        return t.read_dtcs(mask)


__all__ = ["Tester", "TesterError", "NoResponse", "Negative", "scan", "read_dtcs", "ECUS",
           "FAILED_MASK", "STATUS_AVAILABILITY_MASK"]
