"""Fuzz: >= 10,000 random requests per ECU against its UDS node in process (runtime, ISO-TP link,
server), through a can-isotp tester link, plus malformed ISO-TP frames. Every well-formed
request is answered (or suppressed as ISO 14229 says), nothing raises, answers are
well-formed, and the node still answers TesterPresent at the end."""
from __future__ import annotations

import random
import zlib

import pytest

from ecu.common.nvm import NvmStore
from ecu.common.runtime import Runtime
from ecu.common.uds.node import UdsNode
from ecu.common.uds.transport import IsoTpLink
from ecu.mcu.state import McuInputs, McuOutputs
from ecu.vcu.state import VcuOutputs
from hil_sim.core.dbc import load_dbc

REQUESTS_PER_ECU = 10_000
SIDS = (0x10, 0x11, 0x14, 0x19, 0x22, 0x27, 0x28, 0x2E, 0x31, 0x3E, 0x85, 0xBA, 0x00, 0xFF)
SUPPRESSIBLE = {0x10, 0x11, 0x3E, 0x28, 0x85}
NRCS = {0x11, 0x12, 0x13, 0x14, 0x21, 0x22, 0x31, 0x7F}


class FakeClock:
    kind = "virtual"

    def __init__(self):
        self.t = 0.0

    def now_s(self):
        return self.t

    def wait_until(self, t):
        self.t = max(self.t, t)
        return self.t

    def frame_time(self, msg):
        return self.t


class Wire:
    """The bus between the ECU node and the tester link: frames queued each way."""

    def __init__(self):
        self.to_tester = []

    def send(self, msg, timeout=None):
        self.to_tester.append(msg)

    def recv(self, timeout=None):
        return None


class Wiring:
    def __init__(self, node):
        self.last_out = VcuOutputs(vx_est_m_s=0.0) if node == "VCU" else McuOutputs(mcu_mode=1)
        self.last_inputs = None if node == "VCU" else McuInputs(vx_est_m_s=0.0)


def _node(node):
    db = load_dbc()
    clock = FakeClock()
    wire = Wire()
    rt = Runtime(node, wire, clock, db, handle_signals=False)
    rt.every(0.01, lambda now: None, name="control")
    uds = UdsNode(rt, Wiring(node), calibration=None, nvm=NvmStore(None, node))
    tester = IsoTpLink(uds.link.tx_id, uds.link.rx_id, lambda m: rt._dispatch(m, clock.t), clock.now_s)
    return rt, uds, clock, wire, tester


def _exchange(uds, clock, wire, tester, max_ticks=40):
    """Run ECU task + tester link tick by tick until a final response (not 0x78) or max_ticks."""
    got = []
    for _ in range(max_ticks):
        clock.t += 0.01
        uds.task(clock.t)
        while wire.to_tester:
            tester.on_frame(wire.to_tester.pop(0))
        for resp in tester.process():
            got.append(resp)
        if got and not (got[-1][0] == 0x7F and got[-1][2] == 0x78) and not uds.server.pending:
            return got
    return got


def _request(rng):
    sid = rng.choice(SIDS)
    n = rng.choice((0, 1, 1, 2, 3, 3, 4, 5, 6, 8, 12, 20))
    body = bytes(rng.randrange(256) for _ in range(n))
    if sid == 0x22 and rng.random() < 0.5:
        body = b"".join(rng.choice((b"\xF1\x90", b"\xF1\x89", b"\x01\x02", b"\x02\x01", b"\xAB\xCD"))
                        for _ in range(rng.randint(1, 4)))
    if sid == 0x10 and rng.random() < 0.3:
        body = bytes((rng.choice((0x01, 0x03, 0x83)),))
    if sid == 0x11:
        body = bytes((rng.choice((0x02, 0x04, 0x7F)),)) + body[1:]      # never a real reset here
    return bytes((sid,)) + body


@pytest.mark.parametrize("node", ["VCU", "MCU_F", "MCU_R"])
def test_ten_thousand_random_requests(node):
    rng = random.Random(zlib.crc32(node.encode()))
    rt, uds, clock, wire, tester = _node(node)
    answered = suppressed = 0
    for i in range(REQUESTS_PER_ECU):
        req = _request(rng)
        tester.send(req)
        got = _exchange(uds, clock, wire, tester)
        final = [g for g in got if not (g[0] == 0x7F and len(g) == 3 and g[2] == 0x78)]
        if not final:
            assert len(req) >= 2 and req[0] in SUPPRESSIBLE and req[1] & 0x80, \
                f"request {req.hex()} (#{i}) got no answer: {[g.hex() for g in got]}"
            suppressed += 1
            continue
        resp = final[-1]
        assert resp[0] == req[0] + 0x40 or (resp[0] == 0x7F and resp[1] == req[0] and resp[2] in NRCS), \
            f"request {req.hex()} -> {resp.hex()}"
        if req[0] in (0xBA, 0x00, 0xFF, 0x27, 0x31):
            assert resp == bytes((0x7F, req[0], 0x11))
        answered += 1
        if rng.random() < 0.02:           # now and then a malformed physical frame in between
            junk = bytes(rng.randrange(256) for _ in range(rng.randint(0, 8)))
            rt._dispatch(_frame(uds.link.rx_id, junk), clock.t)
            clock.t += 0.01
            uds.task(clock.t)                 # the ECU's reaction to it (e.g. a flow control
            wire.to_tester.clear()            # overflow) is not the tester's business
    assert answered + suppressed == REQUESTS_PER_ECU and answered > 0.9 * REQUESTS_PER_ECU
    tester.send(b"\x3E\x00")
    assert _exchange(uds, clock, wire, tester)[-1] == b"\x7E\x00"


def _frame(can_id, data):
    import can

    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def test_malformed_iso_tp_is_dropped_or_answered_per_the_standard():
    rt, uds, clock, wire, tester = _node("MCU_F")
    rx = uds.link.rx_id
    # oversized first frame (4000 bytes > 256): flow control with status overflow
    rt._dispatch(_frame(rx, bytes((0x1F, 0xA0, 0x22, 0xF1, 0x90, 0, 0, 0))), clock.t)
    uds.task(clock.t)
    assert [m.data[0] for m in wire.to_tester] == [0x32]             # FC, FS = 2 overflow
    wire.to_tester.clear()
    # a consecutive frame with no first frame, a wrong PCI type, an empty frame: dropped
    for data in (bytes((0x21, 1, 2, 3, 4, 5, 6, 7)), bytes((0x45, 0x22, 0xF1)), b"", bytes((0x00,))):
        rt._dispatch(_frame(rx, data), clock.t)
    uds.task(clock.t)
    assert wire.to_tester == []
    # a first frame, then a consecutive frame with a wrong sequence number: reception aborted
    rt._dispatch(_frame(rx, bytes((0x10, 0x09, 0x22, 0xF1, 0x90, 0xF1, 0x89, 0xF1))), clock.t)
    uds.task(clock.t)
    assert wire.to_tester[0].data[0] == 0x30                         # FC continue to send
    wire.to_tester.clear()
    rt._dispatch(_frame(rx, bytes((0x23, 0x87, 0xF1, 0x8C, 0, 0, 0, 0))), clock.t)
    uds.task(clock.t)
    assert wire.to_tester == [] and uds.link.errors.get("WrongSequenceNumberError") == 1
    # functional: multi-frame requests are not allowed, a good single frame is answered
    func = 0x7DF
    rt._dispatch(_frame(func, bytes((0x10, 0x09, 0x22, 0xF1, 0x90, 0xF1, 0x89, 0xF1))), clock.t)
    rt._dispatch(_frame(func, bytes((0x08, 0x3E, 0x00))), clock.t)   # length 8 > 7 in a single frame
    uds.task(clock.t)
    assert wire.to_tester == [] and uds.link.functional_dropped == 2
    rt._dispatch(_frame(func, bytes((0x02, 0x3E, 0x00, 0xAA, 0xAA, 0xAA, 0xAA, 0xAA))), clock.t)
    uds.task(clock.t)
    assert bytes(wire.to_tester[0].data[:3]) == bytes((0x02, 0x7E, 0x00)) and len(wire.to_tester[0].data) == 8
    # a new request after the garbage is served as usual
    wire.to_tester.clear()
    tester.send(bytes((0x22, 0xF1, 0x90, 0xF1, 0x89)))
    resp = _exchange(uds, clock, wire, tester)[-1]
    assert resp[:3] == b"\x62\xF1\x90" and len(resp) == 3 + 17 + 2 + 8


def test_an_idle_link_stays_idle_without_looking_at_can_isotp_until_a_frame_or_a_response_reaches_it():
    """`IsoTpLink.process` on a link that was idle at its last look and has had nothing since
    (no frame, no response queued) changes nothing and does not look into can-isotp's queues; a
    frame or a response wakes it (requests and multi-frame answers still go through)."""
    rt, uds, clock, wire, tester = _node("VCU")
    assert uds.link.process() == []                     # idle: remembered
    stack = uds.link.stack
    queues = (stack.tx_queue, stack.rx_queue)

    class Untouchable:
        def empty(self):
            raise AssertionError("an idle link looked into can-isotp's queues")

    stack.tx_queue = stack.rx_queue = Untouchable()
    for _ in range(3):
        clock.t += 0.01
        uds.task(clock.t)
    stack.tx_queue, stack.rx_queue = queues
    tester.send(b"\x22\xF1\x90")                        # VIN: a multi-frame answer
    got = _exchange(uds, clock, wire, tester)
    assert got and got[-1][:3] == b"\x62\xF1\x90", [g.hex() for g in got]
    tester.send(b"\x3E\x00")                            # and the next request after it
    got = _exchange(uds, clock, wire, tester)
    assert got == [b"\x7E\x00"], [g.hex() for g in got]
