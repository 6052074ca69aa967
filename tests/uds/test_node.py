"""The UDS node on a real MCU wiring: calibration DIDs, 0x2E into the NVM, in effect after a
reset (build_controller applies the NVM values), the calibration hash follows."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ecu.common.nvm import NvmStore
from ecu.common.runtime import Runtime
from ecu.common.uds.node import UdsNode, calibration_hash
from ecu.common.uds.transport import IsoTpLink
from ecu.mcu.process import McuProcess, build_controller
from hil_sim.core.dbc import load_dbc

sys.path.insert(0, str(Path(__file__).parent))
from test_fuzz import FakeClock, Wire, _exchange  # noqa: E402


def _mcu(nvm):
    args = argparse.Namespace(calibration=None, axle="front")
    controller = build_controller(args, nvm)
    clock, wire = FakeClock(), Wire()
    rt = Runtime("MCU_F", wire, clock, load_dbc(), handle_signals=False)
    proc = McuProcess(rt, controller, "front")
    uds = UdsNode(rt, proc, calibration=controller.cal, nvm=nvm)
    tester = IsoTpLink(uds.link.tx_id, uds.link.rx_id, lambda m: rt._dispatch(m, clock.t), clock.now_s)
    return controller, rt, uds, clock, wire, tester


def _ask(env, req: bytes) -> bytes:
    _, _, uds, clock, wire, tester = env
    tester.send(req)
    return _exchange(uds, clock, wire, tester)[-1]


def test_write_calibration_did_persists_and_applies_after_reset(tmp_path):
    nvm = NvmStore(tmp_path / "MCU_F.json", "MCU_F")
    env = _mcu(nvm)
    controller = env[0]
    default = controller.cal.mcu.trac_ramp_down_nm_s
    assert _ask(env, bytes.fromhex("220311")) == bytes.fromhex("620311") + int(round(default / 10)).to_bytes(2, "big")
    hash_before = _ask(env, bytes.fromhex("22F1A0"))[3:]
    assert hash_before == calibration_hash(controller.cal)[:8]
    assert _ask(env, bytes.fromhex("1003"))[:2] == b"\x50\x03"
    assert _ask(env, bytes.fromhex("2E03110FA0")) == bytes.fromhex("6E0311")     # 4000 * 10 Nm/s
    assert _ask(env, bytes.fromhex("220311")) == bytes.fromhex("6203110FA0")     # stored value
    assert NvmStore(tmp_path / "MCU_F.json", "MCU_F").get("calibration") == {"mcu.trac_ramp_down_nm_s": 40000.0}
    assert _ask(env, bytes.fromhex("1101")) == b"\x51\x01"
    assert env[1].stop_reason == "ecu_reset"
    # the power cycle: run_ecu builds the ECU again from the same NVM
    again = _mcu(NvmStore(tmp_path / "MCU_F.json", "MCU_F"))
    assert again[0].cal.mcu.trac_ramp_down_nm_s == 40000.0
    assert _ask(again, bytes.fromhex("22F1A0"))[3:] != hash_before
    assert again[2].nvm.get("operation_cycles") == 2
