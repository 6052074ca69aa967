"""A UDS server (ISO 14229-1): request bytes in, response bytes out, on the ECU's clock.

`UdsServer.handle(request, now_s, functional)` returns the response to send now
(or None: suppressed or nothing to say); `UdsServer.poll(now_s)` returns what
falls due later (the final response of a service that outlasts P2server, after
its 0x78 responsePending) and applies the S3server timeout. The server never
raises on a request: every malformed one gets its negative response.

Services: 0x10 DiagnosticSessionControl (0x01 default, 0x03 extended), 0x3E
TesterPresent, 0x22 ReadDataByIdentifier (several DIDs), 0x19 ReadDTCInformation
(0x01, 0x02, 0x04, 0x06, 0x0A), 0x14 ClearDiagnosticInformation (0xFFFFFF or one
DTC), 0x11 ECUReset (0x01 hard), 0x2E WriteDataByIdentifier, 0x28
CommunicationControl and 0x85 ControlDTCSetting (the last three in the extended
session only). NRC checks follow the order of ISO 14229-1 figure 5 / 7: service
(0x11), session (0x7F), length (0x13), sub-function (0x12), data (0x31),
conditions (0x22). Functional requests get no 0x11/0x12/0x31/0x7E/0x7F
(ISO 14229-1 7.5), and a set suppressPosRspMsgIndicationBit (0x80 of the
sub-function) suppresses positive responses only.

What the server reads and changes is given by the node (`ecu.common.uds.node`):
``read_did(spec)`` -> value, ``write_did(spec, value)``, the `FaultMemory`,
``vehicle_speed()`` for the write condition, ``on_reset()`` and
``comm_control(rx_on, tx_on)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from ecu.common.dtc import STATUS_AVAILABILITY_MASK, dtc_code

DEFAULT_SESSION, EXTENDED_SESSION = 0x01, 0x03
SESSIONS = {DEFAULT_SESSION: "default", EXTENDED_SESSION: "extended"}

# negative response codes (ISO 14229-1 annex A)
NRC_SERVICE_NOT_SUPPORTED = 0x11
NRC_SUBFUNCTION_NOT_SUPPORTED = 0x12
NRC_INCORRECT_LENGTH = 0x13
NRC_BUSY_REPEAT = 0x21
NRC_CONDITIONS_NOT_CORRECT = 0x22
NRC_REQUEST_OUT_OF_RANGE = 0x31
NRC_RESPONSE_PENDING = 0x78
NRC_SERVICE_NOT_IN_SESSION = 0x7F
NRC_NAMES = {0x11: "serviceNotSupported", 0x12: "subFunctionNotSupported",
             0x13: "incorrectMessageLengthOrInvalidFormat", 0x21: "busyRepeatRequest",
             0x22: "conditionsNotCorrect", 0x31: "requestOutOfRange", 0x78: "responsePending",
             0x7E: "subFunctionNotSupportedInActiveSession",
             0x7F: "serviceNotSupportedInActiveSession"}
_SUPPRESSED_ON_FUNCTIONAL = {0x11, 0x12, 0x31, 0x7E, 0x7F}

SID_SESSION, SID_RESET, SID_CLEAR, SID_READ_DTC, SID_READ_DID = 0x10, 0x11, 0x14, 0x19, 0x22
SID_WRITE_DID, SID_COMM_CONTROL, SID_TESTER_PRESENT, SID_DTC_SETTING = 0x2E, 0x28, 0x3E, 0x85
EXTENDED_ONLY = {SID_WRITE_DID, SID_COMM_CONTROL, SID_DTC_SETTING}
ALL_DTCS = 0xFFFFFF
SNAPSHOT_FIRST, SNAPSHOT_LATEST = 0x01, 0x02     # freeze frame records: first and latest occurrence
MAX_RESPONSE = 4095                 # ISO 15765-2 classic addressing, 12-bit length


class _Nrc(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


@dataclass
class _Pending:
    sid: int
    t_request_s: float
    t_done_s: float
    finish: Callable[[], bytes | None]
    t_last_pending_s: float


def negative(sid: int, code: int) -> bytes:
    return bytes((0x7F, sid & 0xFF, code))


class UdsServer:
    def __init__(self, node: str, tables, fault_memory, *, read_did: Callable, write_did: Callable,
                 vehicle_speed: Callable[[], float], on_reset: Callable[[], None],
                 comm_control: Callable[[bool, bool], None], snapshot_dids=None) -> None:
        self.node = node
        self.tables = tables
        self.dtc = fault_memory
        self.dids = tables.dids_of(node)
        self.snapshot_dids = tuple(snapshot_dids if snapshot_dids is not None else tables.snapshot_dids)
        self.supported = {d.number: d.code for d in tables.dtcs_of(node).values()}
        t = tables.timing
        self.p2_s = t["p2_server_ms"] / 1000.0
        self.p2_star_s = t["p2_star_server_ms"] / 1000.0
        self.s3_s = t["s3_server_ms"] / 1000.0
        self.erase_s = t["nvm_erase_ms"] / 1000.0
        self.max_dids = int(t["max_dids_per_request"])
        self.write_max_speed_m_s = float(t["write_max_speed_m_s"])
        self._read_did, self._write_did = read_did, write_did
        self._vehicle_speed, self._on_reset, self._comm_control = vehicle_speed, on_reset, comm_control
        self.session = DEFAULT_SESSION
        self.last_request_s: float | None = None
        self.rx_on = self.tx_on = True
        self.pending: _Pending | None = None
        self.requests = 0
        self.negatives = 0
        self._handlers = {SID_SESSION: self._session, SID_TESTER_PRESENT: self._tester_present,
                          SID_READ_DID: self._read_dids, SID_READ_DTC: self._read_dtc_info,
                          SID_CLEAR: self._clear, SID_RESET: self._reset, SID_WRITE_DID: self._write,
                          SID_COMM_CONTROL: self._communication_control,
                          SID_DTC_SETTING: self._control_dtc_setting}

    # ------------------------------------------------------------------ entry points
    def handle(self, request: bytes, now_s: float, functional: bool = False) -> bytes | None:
        """The response to ``request`` (None: none to send)."""
        if not request:
            return None
        self.requests += 1
        self.last_request_s = now_s
        sid = request[0]
        if self.pending is not None:
            return self._nrc(sid, NRC_BUSY_REPEAT, functional)
        handler = self._handlers.get(sid)
        try:
            if handler is None:
                raise _Nrc(NRC_SERVICE_NOT_SUPPORTED)
            if sid in EXTENDED_ONLY and self.session != EXTENDED_SESSION:
                raise _Nrc(NRC_SERVICE_NOT_IN_SESSION)
            response, suppress = handler(bytes(request), now_s)
        except _Nrc as exc:
            return self._nrc(sid, exc.code, functional)
        if response is not None and len(response) > MAX_RESPONSE:
            return self._nrc(sid, 0x14, functional)          # responseTooLong
        return None if suppress else response

    def poll(self, now_s: float) -> list[bytes]:
        """Responses due at ``now_s``; falls back to the default session after S3server."""
        out = []
        p = self.pending
        if p is not None:
            if now_s >= p.t_done_s:
                self.pending = None
                final = p.finish()
                if final is not None:
                    out.append(final)
            elif now_s - p.t_last_pending_s >= 0.8 * self.p2_star_s:
                p.t_last_pending_s = now_s
                out.append(negative(p.sid, NRC_RESPONSE_PENDING))
        if (self.session != DEFAULT_SESSION and self.pending is None and self.last_request_s is not None
                and now_s - self.last_request_s > self.s3_s):
            self._enter_default()
        return out

    def _nrc(self, sid: int, code: int, functional: bool) -> bytes | None:
        self.negatives += 1
        if functional and code in _SUPPRESSED_ON_FUNCTIONAL:
            return None
        return negative(sid, code)

    @staticmethod
    def _sub(req: bytes) -> tuple[int, bool]:
        return req[1] & 0x7F, bool(req[1] & 0x80)

    # ------------------------------------------------------------------ 0x10, 0x3E
    def _enter_default(self) -> None:
        self.session = DEFAULT_SESSION
        self._set_comm(True, True)
        self.dtc.setting_enabled = True

    def _session(self, req: bytes, now_s: float):
        if len(req) != 2:
            raise _Nrc(NRC_INCORRECT_LENGTH)
        sub, suppress = self._sub(req)
        if sub not in SESSIONS:
            raise _Nrc(NRC_SUBFUNCTION_NOT_SUPPORTED)
        if sub == DEFAULT_SESSION:
            self._enter_default()
        self.session = sub
        p2 = int(round(self.p2_s * 1000))
        p2_star = int(round(self.p2_star_s * 100))          # 10 ms resolution
        return bytes((0x50, sub)) + p2.to_bytes(2, "big") + p2_star.to_bytes(2, "big"), suppress

    def _tester_present(self, req: bytes, now_s: float):
        if len(req) != 2:
            raise _Nrc(NRC_INCORRECT_LENGTH)
        sub, suppress = self._sub(req)
        if sub != 0x00:
            raise _Nrc(NRC_SUBFUNCTION_NOT_SUPPORTED)
        return bytes((0x7E, 0x00)), suppress

    # ------------------------------------------------------------------ 0x22, 0x2E
    def _read_dids(self, req: bytes, now_s: float):
        if len(req) < 3 or len(req) % 2 == 0 or (len(req) - 1) // 2 > self.max_dids:
            raise _Nrc(NRC_INCORRECT_LENGTH)
        out = bytearray((0x62,))
        found = 0
        for i in range(1, len(req), 2):
            did = (req[i] << 8) | req[i + 1]
            spec = self.dids.get(did)
            if spec is None:
                continue                                   # ISO: unsupported DIDs are skipped
            found += 1
            out += req[i:i + 2] + spec.encode(self._read_did(spec))
        if not found:
            raise _Nrc(NRC_REQUEST_OUT_OF_RANGE)
        return bytes(out), False

    def _write(self, req: bytes, now_s: float):
        if len(req) < 4:
            raise _Nrc(NRC_INCORRECT_LENGTH)
        did = (req[1] << 8) | req[2]
        spec = self.dids.get(did)
        if spec is None or not spec.write:
            raise _Nrc(NRC_REQUEST_OUT_OF_RANGE)
        if len(req) - 3 != spec.size:
            raise _Nrc(NRC_INCORRECT_LENGTH)
        if abs(self._vehicle_speed()) > self.write_max_speed_m_s:
            raise _Nrc(NRC_CONDITIONS_NOT_CORRECT)
        value = spec.decode(req[3:])
        if not spec.in_range(value):
            raise _Nrc(NRC_REQUEST_OUT_OF_RANGE)
        self._write_did(spec, value)
        return bytes((0x6E,)) + req[1:3], False

    # ------------------------------------------------------------------ 0x19
    def _statuses(self):
        """(number, code, status byte) of every supported DTC, by number."""
        rows = {}
        for number, code in self.supported.items():
            d = self.dtc.get(code)
            rows[number] = (code, d.status_byte if d is not None else 0x50)
        for d in self.dtc.defined():                      # codes set outside the table
            try:
                number = d.number
            except ValueError:
                continue
            rows.setdefault(number, (d.code, d.status_byte))
        return [(n, c, s & STATUS_AVAILABILITY_MASK) for n, (c, s) in sorted(rows.items())]

    def _dtc_of(self, req: bytes, at: int) -> tuple[int, str]:
        number = int.from_bytes(req[at:at + 3], "big")
        code = self.supported.get(number)
        if code is None:
            d = self.dtc.get(dtc_code(number))
            if d is None or d.number != number:
                raise _Nrc(NRC_REQUEST_OUT_OF_RANGE)
            code = d.code
        return number, code

    def _read_dtc_info(self, req: bytes, now_s: float):
        if len(req) < 2:
            raise _Nrc(NRC_INCORRECT_LENGTH)
        sub = req[1] & 0x7F
        if sub in (0x01, 0x02):
            if len(req) != 3:
                raise _Nrc(NRC_INCORRECT_LENGTH)
            mask = req[2]
            rows = [(n, s) for n, _, s in self._statuses() if s & mask]
            if sub == 0x01:
                return bytes((0x59, 0x01, STATUS_AVAILABILITY_MASK, 0x01)) + len(rows).to_bytes(2, "big"), False
            out = bytearray((0x59, 0x02, STATUS_AVAILABILITY_MASK))
            for n, s in rows:
                out += n.to_bytes(3, "big") + bytes((s,))
            return bytes(out), False
        if sub == 0x0A:
            if len(req) != 2:
                raise _Nrc(NRC_INCORRECT_LENGTH)
            out = bytearray((0x59, 0x0A, STATUS_AVAILABILITY_MASK))
            for n, _, s in self._statuses():
                out += n.to_bytes(3, "big") + bytes((s,))
            return bytes(out), False
        if sub in (0x04, 0x06):
            if len(req) != 6:
                raise _Nrc(NRC_INCORRECT_LENGTH)
            number, code = self._dtc_of(req, 2)
            record = req[5]
            d = self.dtc.get(code)
            status = (d.status_byte if d is not None else 0x50) & STATUS_AVAILABILITY_MASK
            out = bytearray((0x59, sub)) + number.to_bytes(3, "big") + bytes((status,))
            if sub == 0x04:
                if record not in (SNAPSHOT_FIRST, SNAPSHOT_LATEST, 0xFF):
                    raise _Nrc(NRC_REQUEST_OUT_OF_RANGE)
                for number_, snap in ((SNAPSHOT_FIRST, d.snapshot if d else None),
                                      (SNAPSHOT_LATEST, d.last_snapshot if d else None)):
                    if snap and record in (0xFF, number_):
                        out += bytes((number_, len(self.snapshot_dids)))
                        for spec in self.snapshot_dids:
                            out += spec.id.to_bytes(2, "big") + spec.encode(snap.get(spec.field))
                return bytes(out), False
            records = {e["record"] for e in self.tables.extended_data}
            if record != 0xFF and record not in records:
                raise _Nrc(NRC_REQUEST_OUT_OF_RANGE)
            values = {0x01: min(255, d.count if d else 0), 0x02: min(255, d.aging if d else 0)}
            for r in sorted(records):
                if record in (0xFF, r):
                    out += bytes((r, values.get(r, 0)))
            return bytes(out), False
        raise _Nrc(NRC_SUBFUNCTION_NOT_SUPPORTED)

    # ------------------------------------------------------------------ 0x14
    def _clear(self, req: bytes, now_s: float):
        if len(req) != 4:
            raise _Nrc(NRC_INCORRECT_LENGTH)
        group = int.from_bytes(req[1:4], "big")
        if group == ALL_DTCS:
            codes = None
        else:
            _, code = self._dtc_of(req, 1)
            codes = [code]

        def finish() -> bytes:
            self.dtc.clear_diagnostic_information(codes)
            return bytes((0x54,))

        if self.erase_s <= 0.0:
            return finish(), False
        # the NVM erase outlasts P2server: 0x78 now, the final response when it is done
        self.pending = _Pending(SID_CLEAR, now_s, now_s + self.erase_s, finish, now_s)
        return negative(SID_CLEAR, NRC_RESPONSE_PENDING), False

    # ------------------------------------------------------------------ 0x11, 0x28, 0x85
    def _reset(self, req: bytes, now_s: float):
        if len(req) != 2:
            raise _Nrc(NRC_INCORRECT_LENGTH)
        sub, suppress = self._sub(req)
        if sub != 0x01:
            raise _Nrc(NRC_SUBFUNCTION_NOT_SUPPORTED)
        self._on_reset()                   # the node resets after this response is sent
        return bytes((0x51, sub)), suppress

    def _set_comm(self, rx_on: bool, tx_on: bool) -> None:
        if (rx_on, tx_on) != (self.rx_on, self.tx_on):
            self.rx_on, self.tx_on = rx_on, tx_on
            self._comm_control(rx_on, tx_on)

    def _communication_control(self, req: bytes, now_s: float):
        if len(req) != 3:
            raise _Nrc(NRC_INCORRECT_LENGTH)
        sub, suppress = self._sub(req)
        if sub > 0x03:
            raise _Nrc(NRC_SUBFUNCTION_NOT_SUPPORTED)
        comm_type = req[2] & 0x03
        if comm_type == 0 or req[2] & 0xFC:
            raise _Nrc(NRC_REQUEST_OUT_OF_RANGE)
        if comm_type & 0x01:               # normal communication messages (no NM on this bench)
            self._set_comm(rx_on=sub in (0x00, 0x01), tx_on=sub in (0x00, 0x02))
        return bytes((0x68, sub)), suppress

    def _control_dtc_setting(self, req: bytes, now_s: float):
        if len(req) < 2:
            raise _Nrc(NRC_INCORRECT_LENGTH)
        sub, suppress = self._sub(req)
        if sub not in (0x01, 0x02):
            raise _Nrc(NRC_SUBFUNCTION_NOT_SUPPORTED)
        self.dtc.setting_enabled = sub == 0x01
        return bytes((0xC5, sub)), suppress
