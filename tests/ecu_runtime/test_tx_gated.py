"""The TX layer's one-pass encoder (`gated_encoder`) against its general path: the same
payloads, errors, counters and saturation records on every DBC message, for values in and
out of range, of other types, missing and unknown signals; and `HilSimBus.send_fields`
against `send` of the message it stands for."""
from __future__ import annotations

import math
import random
import struct
import threading

import can
import pytest

from hil_sim.core.dbc import E2E_SIGNALS, STATUS_COUNTER
from hil_sim.core.tx import TxLayer


class _Capture:
    """A bus without ``send_fields``: the TX layer hands it messages."""

    def __init__(self) -> None:
        self.sent: list[can.Message] = []

    def send(self, msg, timeout=None) -> None:
        self.sent.append(msg)


def _value(rnd: random.Random, sig):
    lo = -50.0 if sig.minimum is None else sig.minimum
    hi = 50.0 if sig.maximum is None else sig.maximum
    r = rnd.random()
    if r < 0.55:
        return rnd.uniform(lo, hi)
    if r < 0.65:
        return rnd.choice([lo, hi, 0, -0.0, int(lo), int(hi)])
    if r < 0.75:
        return rnd.randint(int(lo) - 3, int(hi) + 3)           # ints, some outside the range
    if r < 0.8:
        return rnd.choice([True, False])
    if r < 0.88:
        return rnd.uniform(lo - (hi - lo), hi + (hi - lo))      # saturated
    if r < 0.94:
        return rnd.choice([math.nan, math.inf, -math.inf])
    return rnd.choice(["x", None, 1e300, -1e300])


def _outcome(tx: TxLayer, name: str, signals):
    try:
        r = bytes(tx.encode(name, None if signals is None else dict(signals)))
    except Exception as exc:  # noqa: BLE001 - the error itself is compared
        r = ("error", type(exc), str(exc))
    e = tx.entry(name)
    return (r, e.status_counter, e.protector.counter if e.protector else None, tx.saturations,
            tx.invalid_values, list(tx.saturated.items()))


def test_gated_encoder_equals_the_general_path(db):
    rnd = random.Random(12)
    node_of = {m.name: m.senders[0] for m in db.messages if m.senders}
    for m in db.messages:
        fast, ref = TxLayer(db, _Capture(), node_of.get(m.name)), TxLayer(db, _Capture(), node_of.get(m.name))
        assert fast.entry(m.name).gated is not None, m.name      # the bench DBC: all fast layouts
        ref.entry(m.name).gated = None                           # the general path only
        names = [s.name for s in m.signals]
        for k in range(400):
            r = rnd.random()
            if r < 0.05:
                signals = None
            elif r < 0.1:
                signals = {}
            else:
                picked = rnd.sample(names, rnd.randint(1, len(names)))
                signals = {n: _value(rnd, m.get_signal_by_name(n)) for n in picked}
                if rnd.random() < 0.5:             # mostly plain, in-range values (the usual frame)
                    signals = {n: rnd.uniform(*(sorted((m.get_signal_by_name(n).minimum or 0.0,
                                                        m.get_signal_by_name(n).maximum or 1.0))))
                               for n in picked if n not in E2E_SIGNALS and n != STATUS_COUNTER}
                if rnd.random() < 0.03:
                    signals["NoSuchSignal"] = 1.0
            assert _outcome(fast, m.name, signals) == _outcome(ref, m.name, signals), (m.name, k, signals)


def test_gated_encoder_takes_the_usual_frame(db):
    """In-range floats, ints and flags (bools) take the one pass (the general path is not run)."""
    tx = TxLayer(db, _Capture(), "VCU")
    e = tx.entry("VCU_AxleReq_F")
    calls = []
    gated = e.gated
    e.gated = lambda signals, late: calls.append(gated(signals, late) is not None) or gated(signals, late)
    tx.send("VCU_AxleReq_F", {"ReqMode": 1, "TracForceTarget": 1500.0})
    assert calls == [True] and tx.saturations == 0
    ref = TxLayer(db, _Capture(), "VCU")
    ref.entry("VCU_AxleReq_F").gated = None
    ref.entry("VCU_AxleReq_F").protector.counter = e.protector.counter      # one frame sent above
    for flags in ({"TvEnable": True, "SpeedHold": False}, {"TvEnable": False, "SpeedHold": True}):
        calls.clear()
        assert tx.encode("VCU_AxleReq_F", dict(flags, ReqMode=1)) == ref.encode("VCU_AxleReq_F", dict(flags, ReqMode=1))
        assert calls == [True]
    tx.send("VCU_AxleReq_F", {"TracForceTarget": 1e9})          # saturated: the general path
    assert tx.saturations == 1 and len(tx._bus.sent) == 2
    assert len({bytes(m.data[2:]) for m in tx._bus.sent}) == 2


@pytest.mark.parametrize("lane", [True, False])
def test_send_fields_sends_what_send_sends(lane, monkeypatch, tmp_path):
    """The same records (socket) or lane tuples as `send` of the equivalent message, and the
    same errors for a frame out of range."""
    from hil_sim.bus import local
    from hil_sim.bus.client import HilSimBus

    class Probe(HilSimBus):
        def __init__(self) -> None:          # no server: only the encoding path is exercised
            self._lost = False
            self._lane = lane
            self._in_tick = False
            self._txbuf: list = []
            self._send_lock = threading.Lock()
            self.items: list = []

        def _send_items(self, items, now=False) -> None:
            self.items.extend(items)

        def _send_raw(self, data, now=False) -> None:
            self.items.append(bytes(data))

    assert local.LANE
    a, b = Probe(), Probe()
    for can_id, ext, data in [(0x100, False, bytearray(8)), (0x7FF, False, bytearray(b"\x01\x02")),
                              (0x1ABCDE, True, bytearray(b"")), (0x1FFFFFFF, True, bytearray(range(8)))]:
        a.send_fields(can_id, ext, data)
        b.send(can.Message(arbitration_id=can_id, is_extended_id=ext, data=data, check=False))
    assert a.items == b.items and len(a.items) == 4
    if lane:                                 # inside a tick: the tick's buffer gets those tuples
        a._in_tick = True
        for can_id, ext, data in [(0x100, False, bytearray(8)), (0x1FFFFFFF, True, bytearray(range(8)))]:
            a.send_fields(can_id, ext, data)
        assert a._txbuf == [b.items[0], b.items[3]] and len(a.items) == 4
        a._in_tick = False
    for can_id, ext, data in [(0x800, False, bytearray(1)), (0x100, False, bytearray(9))]:
        with pytest.raises(ValueError) as ea:
            a.send_fields(can_id, ext, data)
        with pytest.raises(ValueError) as eb:
            b.send(can.Message(arbitration_id=can_id, is_extended_id=ext, data=data, check=False))
        assert str(ea.value) == str(eb.value)
    # an id that is negative or not an integer fails as packing the socket's record does, on both paths
    for can_id in (-1, 1.5):
        with pytest.raises(struct.error):
            a.send_fields(can_id, False, bytearray(1))
        with pytest.raises(struct.error):
            b.send(can.Message(arbitration_id=can_id, data=bytearray(1), check=False))
    assert len(a.items) == len(b.items) == 4


def test_a_message_s_encoders_are_compiled_once_per_process(monkeypatch):
    """`hil_sim.core.tx.prepare` (the campaign's fork server) builds every message's codec and
    one-pass encoder; TX layers built after it compile nothing and encode the same bytes."""
    from hil_sim.core import codec
    from hil_sim.core.dbc import load_dbc
    from hil_sim.core.tx import TxLayer, prepare

    db = load_dbc()
    prepare(db)
    before = TxLayer(db, None, "VCU", check_sender=False)

    def no_compile(*_a, **_k):
        raise AssertionError("compiled again")

    monkeypatch.setattr(codec, "compile", no_compile, raising=False)
    after = TxLayer(db, None, "VCU", check_sender=False)
    for m in db.messages:
        a, b = before.entry(m.name), after.entry(m.name)
        assert (a.gated is None) == (b.gated is None)
        if a.gated is not None:
            assert a.gated is not b.gated                   # each entry its own function
            late = a.status_counter
            assert a.gated({}, late) == b.gated({}, late)
