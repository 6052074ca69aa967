"""The UDS server object (ISO 14229-1) in process: services, status bits, NRCs, sessions, S3."""
from __future__ import annotations

import pytest

from ecu.common.dtc import CDTC, PDTC, TF, TFSLC, TFTOC, TNCSLC, TNCTOC, FaultMemory, dtc_code, dtc_number
from ecu.common.nvm import NvmStore
from ecu.common.uds.server import UdsServer
from ecu.common.uds.tables import load_uds_tables

TABLES = load_uds_tables()


class Env:
    def __init__(self, node="MCU_F", speed=0.0, nvm=None):
        self.nvm = nvm or NvmStore(None, node)
        self.fm = FaultMemory(snapshot_fn=lambda: {"speed_m_s": self.speed, "mode": 1},
                              aging_cycles=TABLES.aging_cycles)
        for d in TABLES.dtcs_of(node).values():
            self.fm.define(d.code, d.description)
        self.fm.load(self.nvm.get("dtcs"))             # as ecu.common.uds.node does at power-up
        self.fm.store = self.nvm
        self.fm.start_operation_cycle()
        self.speed = speed
        self.written = {}
        self.resets = 0
        self.comm = []
        self.srv = UdsServer(node, TABLES, self.fm, read_did=self.read, write_did=self.write,
                             vehicle_speed=lambda: self.speed, on_reset=self.reset,
                             comm_control=lambda rx, tx: self.comm.append((rx, tx)))

    def read(self, spec):
        return {"ident.vin": TABLES.vin, "software_version": "0.1.0"}.get(spec.source, 1.5)

    def write(self, spec, value):
        self.written[spec.id] = value

    def reset(self):
        self.resets += 1

    def req(self, hexstr, t=0.0, functional=False):
        out = self.srv.handle(bytes.fromhex(hexstr), t, functional)
        return None if out is None else out.hex().upper()


def test_dtc_numbers_follow_sae_j2012():
    assert dtc_number("U0100") == 0xC10000
    assert dtc_number("P0300") == 0x030000 and dtc_number("C1234") == 0x523400
    assert dtc_code(0xC10000) == "U0100" and dtc_code(dtc_number("B2A5F")) == "B2A5F"
    with pytest.raises(ValueError):
        dtc_number("X0100")


def test_sessions_tester_present_and_s3_timeout():
    e = Env()
    assert e.req("1003") == "5003" + "0032" + "01F4"            # P2 50 ms, P2* 5000 ms / 10
    assert e.srv.session == 0x03
    assert e.req("3E80", 1.0) is None                            # suppressPosRsp
    assert e.req("3E00", 4.0) == "7E00"
    e.srv.poll(8.9)
    assert e.srv.session == 0x03                                 # 4.9 s since the last request
    e.srv.poll(9.1)
    assert e.srv.session == 0x01                                 # S3server 5 s passed
    assert e.req("1002") == "7F1012" and e.req("10") == "7F1013" and e.req("100301") == "7F1013"
    assert e.req("3E01") == "7F3E12"


def test_read_several_dids_and_unknown_ones():
    e = Env()
    out = bytes.fromhex(e.req("22F190F189"))
    assert out[:3] == b"\x62\xF1\x90" and out[3:20] == TABLES.vin.encode()
    assert out[20:22] == b"\xF1\x89" and out[22:30].rstrip(b" ") == b"0.1.0"
    assert e.req("22F190ABCD").startswith("62F190")               # unsupported DIDs are skipped
    assert e.req("22ABCD") == "7F2231"
    assert e.req("0101".join(["22", ""])) == "7F2231"            # a VCU DID on an MCU
    assert e.req("22F1") == "7F2213" and e.req("22") == "7F2213"
    assert e.req("22" + "F190" * 9) == "7F2213"                    # more than 8 DIDs


def test_unknown_service_and_functional_suppression():
    e = Env()
    assert e.req("BA01") == "7FBA11"
    assert e.req("BA01", functional=True) is None                  # 0x11 suppressed on functional
    assert e.req("22ABCD", functional=True) is None                # 0x31 suppressed
    assert e.req("2E0311", functional=True) is None                # 0x7F suppressed
    assert e.req("3E00", functional=True) == "7E00"


def test_status_bits_through_failure_pass_cycle_aging_and_clear():
    e = Env()
    d = e.fm.get("U0100")
    assert d.status_byte == TNCSLC | TNCTOC
    e.fm.tests_completed(["U0100"], 0.5)
    assert d.status_byte == 0
    e.speed = 12.5
    e.fm.set("U0100", True, 2.03)
    assert d.status_byte == TF | TFTOC | PDTC | CDTC | TFSLC == 0x2F
    assert d.snapshot == {"t_s": 2.03, "speed_m_s": 12.5, "mode": 1}
    e.fm.set("U0100", False, 2.5)
    assert d.status_byte == TFTOC | PDTC | CDTC | TFSLC
    rsp = e.req("190208")
    assert rsp.startswith("59027F") and "C100002E" in rsp
    assert e.req("190108") == "59017F010001"
    # next operation cycle, test passes: pending clears, aging starts
    e.fm.start_operation_cycle()
    assert d.status_byte == PDTC | CDTC | TFSLC | TNCTOC
    e.fm.tests_completed(["U0100"], 0.4)
    e.fm.start_operation_cycle()
    assert d.status_byte == CDTC | TFSLC | TNCTOC and d.aging == 1
    for _ in range(TABLES.aging_cycles):
        e.fm.tests_completed(["U0100"], 0.4)
        e.fm.start_operation_cycle()
    assert not d.status_byte & CDTC and d.status_byte & TFSLC        # aged out, still "since clear"
    # extended data: occurrence 1, aging counter
    ext = bytes.fromhex(e.req("1906C10000FF"))
    assert ext[:6] == bytes.fromhex("5906C10000") + bytes([d.status_byte]) and ext[6:] == bytes([1, 1, 2, d.aging])
    snap = bytes.fromhex(e.req("1904C1000001"))
    assert snap[6:8] == b"\x01\x03" and snap[8:10] == b"\xDD\x00" and int.from_bytes(snap[10:14], "big") == 2030
    assert snap[14:16] == b"\xDD\x01" and int.from_bytes(snap[16:18], "big") == 1250
    # clear one DTC: NVM erase outlasts P2 -> 0x78 first, then 0x54
    assert e.req("14C10000", 10.0) == "7F1478"
    assert e.req("3E00", 10.01) == "7F3E21"                       # busy while erasing
    assert e.srv.poll(10.05) == []
    assert [r.hex() for r in e.srv.poll(10.2)] == ["54"]
    assert d.status_byte == TNCSLC | TNCTOC and d.count == 0 and d.snapshot is None
    assert e.req("14123456") == "7F1431" and e.req("14FFFF") == "7F1413"
    assert e.req("1904C1000003") == "7F1931" and e.req("1904123456FF") == "7F1931"
    assert e.req("19FF") == "7F1912" and e.req("1902") == "7F1913"


def test_supported_dtcs_list_every_table_dtc_of_the_node():
    e = Env("MCU_R")
    rsp = bytes.fromhex(e.req("190A"))
    numbers = {int.from_bytes(rsp[i:i + 3], "big") for i in range(3, len(rsp), 4)}
    assert numbers == {d.number for d in TABLES.dtcs_of("MCU_R").values()}


def test_write_did_only_in_extended_session_at_standstill_and_in_range():
    e = Env()
    assert e.req("2E03110FA0") == "7F2E7F"                         # default session
    e.req("1003")
    assert e.req("2E0311") == "7F2E13"
    assert e.req("2EF19000") == "7F2E31"                           # VIN is not writable
    assert e.req("2E03110F") == "7F2E13"                           # 1 byte for a u16
    assert e.req("2E03110000") == "7F2E31"                         # 0 Nm/s below min
    e.speed = 3.0
    assert e.req("2E03110FA0") == "7F2E22"                         # vehicle moving
    e.speed = 0.0
    assert e.req("2E03110FA0") == "6E0311"
    assert e.written == {0x0311: 40000.0}


def test_reset_communication_control_and_dtc_setting():
    e = Env()
    assert e.req("1101") == "5101" and e.resets == 1
    assert e.req("1102") == "7F1112"
    assert e.req("280301") == "7F287F" and e.req("8502") == "7F857F"
    e.req("1003")
    assert e.req("280301") == "6803" and e.comm == [(False, False)]
    assert e.req("280304") == "7F2831" and e.req("2805") == "7F2813" and e.req("280701") == "7F2812"
    assert e.req("8502") == "C502" and not e.fm.setting_enabled
    assert not e.fm.set("U0100", True, 1.0)                        # DTC setting off: frozen
    e.req("1001")                                                  # default: all back on
    assert e.fm.setting_enabled and e.comm[-1] == (True, True)


def test_fault_memory_persists_through_the_nvm_file(tmp_path):
    path = tmp_path / "nvm" / "MCU_F.json"
    e = Env(nvm=NvmStore(path, "MCU_F"))
    e.fm.tests_completed(["U0100"], 0.4)
    e.fm.set("U0100", True, 2.0)
    assert path.is_file() and not (tmp_path / "nvm" / "MCU_F.json.tmp").exists()
    again = Env(nvm=NvmStore(path, "MCU_F"))                     # a power cycle: a new operation cycle
    d = again.fm.get("U0100")
    assert d.count == 1 and d.first_s == 2.0 and d.status_byte == CDTC | PDTC | TFSLC | TNCTOC
    assert not d.active
    path.write_text("{ broken")
    assert NvmStore(path, "MCU_F").get("dtcs") is None             # corrupt file: kept aside, empty
    assert (tmp_path / "nvm" / "MCU_F.json.bad").exists()
