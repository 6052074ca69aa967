"""The medium model alone: arbitration order, exact frame timing, faults, statistics."""
from __future__ import annotations

import pytest

from hil_sim.bus.frame import BusFrame
from hil_sim.bus.medium import Medium
from hil_sim.bus.medium_faults import FaultSet, MediumFault, MediumFaultError
from hil_sim.bus.protocol import F_EXT, F_RTR
from hil_sim.bus.timing import frame_bits

NS_PER_BIT = 2000          # 500 kbit/s
MS = 1_000_000


def fr(can_id, data=b"\x00" * 8, flags=0, sender="A", seq=0):
    return BusFrame(can_id, flags, len(data), data, 1, sender, seq)


def bits(f: BusFrame) -> int:
    return frame_bits(f.can_id, bool(f.flags & F_EXT), f.dlc, f.data, bool(f.flags & F_RTR))


def test_same_instant_frames_leave_in_id_order_back_to_back():
    m = Medium(500_000)
    frames = [fr(0x300), fr(0x100), fr(0x200)]
    for f in frames:
        m.enqueue(f, 0)
    out = m.run_until(10 * MS)
    assert [f.can_id for _, f in out] == [0x100, 0x200, 0x300]
    t = 0
    for end, f in out:
        t += bits(f) * NS_PER_BIT
        assert end == t


def test_standard_beats_extended_and_data_beats_remote():
    m = Medium(500_000)
    m.enqueue(fr((0x100 << 18) | 5, flags=F_EXT, sender="A"), 0)
    m.enqueue(fr(0x100, b"", flags=F_RTR, sender="B"), 0)
    m.enqueue(fr(0x100, sender="C"), 0)
    out = m.run_until(10 * MS)
    assert [(f.sender_name, f.flags) for _, f in out] == [("C", 0), ("B", F_RTR), ("A", F_EXT)]


def test_low_priority_frame_waits_exactly_for_the_higher_priority_backlog():
    m = Medium(500_000)
    high = [fr(0x100 + i, bytes([i] * 8)) for i in range(20)]
    low = fr(0x7FF, b"\x55" * 8)
    m.enqueue(low, 0)
    for f in high:
        m.enqueue(f, 0)
    out = m.run_until(100 * MS)
    assert out[-1][1] is low
    assert out[-1][0] == (sum(bits(f) for f in high) + bits(low)) * NS_PER_BIT


def test_frame_in_flight_is_not_preempted_and_later_frames_compete_after_it():
    m = Medium(500_000)
    a, c, b = fr(0x300), fr(0x250), fr(0x200)
    m.enqueue(a, 0)
    assert m.run_until(50_000) == []           # a won the idle bus at 0
    m.enqueue(c, 50_000)
    assert m.run_until(100_000) == []          # a still on the wire at 100 us
    m.enqueue(b, 100_000)                      # b arrives while a is in flight
    out = m.run_until(10 * MS)
    assert [f for _, f in out] == [a, b, c]
    ta = bits(a) * NS_PER_BIT
    assert [e for e, _ in out] == [ta, ta + bits(b) * NS_PER_BIT, ta + (bits(b) + bits(c)) * NS_PER_BIT]


def test_decisions_before_the_horizon_are_final():
    m = Medium(500_000)
    a = fr(0x300)
    m.enqueue(a, 0)
    m.run_until(1)                             # a won the idle bus at t=0
    m.enqueue(fr(0x001), 0)
    out = m.run_until(10 * MS)
    assert out[0][1] is a


def test_unlimited_bitrate_zero_duration_still_id_order():
    m = Medium(0)
    for i in (5, 3, 9, 1):
        m.enqueue(fr(i), 7 * MS)
    out = m.run_until(7 * MS, inclusive=True)
    assert [f.can_id for _, f in out] == [1, 3, 5, 9]
    assert {e for e, _ in out} == {7 * MS}


def test_same_id_ties_are_sender_name_then_fifo():
    m = Medium(0)
    m.enqueue(fr(0x10, b"\x02", sender="B", seq=1), 0)
    m.enqueue(fr(0x10, b"\x01", sender="A", seq=2), 0)
    m.enqueue(fr(0x10, b"\x00", sender="A", seq=1), 0)
    out = m.run_until(0, inclusive=True)
    assert [f.data for _, f in out] == [b"\x00", b"\x01", b"\x02"]


def test_stats_count_ids_senders_and_load():
    m = Medium(500_000)
    f = fr(0x123)
    n = 1000
    for i in range(n):
        m.enqueue(fr(0x123, sender="X"), i * MS)
    m.run_until(2_000 * MS)
    snap = m.stats.snapshot(2_000 * MS)
    assert snap["per_id"] == {"0x123": n}
    assert snap["per_sender"] == {"X": n}
    assert snap["load_windows"][0] == pytest.approx(n * bits(f) * NS_PER_BIT / 1e9)


# ---------------------------------------------------------------- faults
def run_with(faults, frames, bitrate=500_000, name_to_id=None, until=100 * MS):
    m = Medium(bitrate, FaultSet(faults, name_to_id or {}))
    out = []
    for t, f in frames:
        out += m.run_until(t)
        m.enqueue(f, t)
    return m, out + m.run_until(until)


def test_drop_by_message_name_only_in_its_window():
    frames = [(i * MS, fr(0x120, seq=i)) for i in range(10)]
    _, out = run_with([MediumFault("drop", "VCU_Test", 0.002, 0.005)], frames, name_to_id={"VCU_Test": 0x120})
    assert [f.seq for _, f in out] == [0, 1, 5, 6, 7, 8, 9]


def test_delay_corrupt_freeze_stale():
    data = [bytes([0xA0 + i, 0x30 | (i & 0xF), i, 0, 0, 0, 0, 0]) for i in range(6)]
    frames = [(i * MS, fr(0x200, data[i], seq=i)) for i in range(6)]
    _, out = run_with([MediumFault("corrupt", 0x200, 0.001, 0.002)], frames)
    assert out[1][1].data[0] == data[1][0] ^ 0xFF and out[2][1].data == data[2]
    _, out = run_with([MediumFault("freeze_counter", "0x200", 0.002, None)], frames)
    assert [f.data[1] & 0xF for _, f in out] == [0, 1, 2, 2, 2, 2]
    assert out[4][1].data[0] == data[4][0] and out[4][1].data[2] == 4    # CRC byte kept as sent
    fs = FaultSet([MediumFault("stale", 0x200, 0.003, 0.005)])
    m = Medium(500_000, fs)
    got = []
    for t, f in frames:
        fs.transitions(t)
        got += m.run_until(t)
        m.enqueue(f, t)
    got += m.run_until(100 * MS)
    assert [f.data for _, f in got] == [data[0], data[1], data[2], data[2], data[2], data[5]]
    _, out = run_with([MediumFault("delay", 0x200, 0.0, None, {"delay_s": 0.0005})], frames[:1])
    assert out[0][0] == 500_000 + bits(frames[0][1]) * NS_PER_BIT


def test_babble_saturates_the_bus_and_starves_other_ids():
    frames = [(i * MS, fr(0x7FF, seq=i)) for i in range(10)]
    _, out = run_with([MediumFault("babble", "rogue", 0.002, 0.006)], frames, until=20 * MS)
    babble = [e for e, f in out if f.can_id == 0]
    assert babble and all(f.sender_name == "rogue" for _, f in out if f.can_id == 0)
    victims = [e for e, f in out if f.can_id == 0x7FF]
    # nothing but babble ends inside the babble window (after the frame in flight at 2 ms)
    assert not [e for e in victims if 0.0023e9 < e < 0.006e9]
    assert len(victims) == 10                  # the backlog goes out afterwards
    gaps = {b - a for a, b in zip(babble, babble[1:])}
    assert gaps == {frame_bits(0, False, 8, bytes(8)) * NS_PER_BIT}


def test_babble_faster_than_the_bus_ends_with_its_window():
    """10 kHz of 8-byte frames is more than 500 kbit/s carries: the babbler sends back to back
    and the bus is free again one frame after the window, not after a backlog of babble."""
    frames = [(i * MS, fr(0x7FF, seq=i)) for i in range(10)]
    _, out = run_with([MediumFault("babble", "rogue", 0.002, 0.006, {"rate_hz": 10_000})], frames, until=20 * MS)
    babble = [e for e, f in out if f.can_id == 0]
    frame_ns = frame_bits(0, False, 8, bytes(8)) * NS_PER_BIT
    assert {b - a for a, b in zip(babble, babble[1:])} == {frame_ns}
    assert babble[-1] <= 0.006e9 + frame_ns
    victims = [e for e, f in out if f.can_id == 0x7FF]
    assert len(victims) == 10 and min(e for e in victims if e > 0.0023e9) <= 0.006e9 + 3 * frame_ns


def test_busoff_drops_a_node_and_counts_error_frames():
    fs = FaultSet([MediumFault("busoff", "MCU_R", 0.0, None)])
    m = Medium(500_000, fs)
    m.enqueue(fr(0x300, sender="MCU_R"), 0)
    m.enqueue(fr(0x301, sender="VCU"), 0)
    out = m.run_until(10 * MS)
    assert [f.sender_name for _, f in out] == ["VCU"]
    assert fs.error_frames == {"MCU_R": 1}


def test_fault_errors_are_one_line():
    with pytest.raises(MediumFaultError, match="unknown kind 'melt'"):
        FaultSet([MediumFault("melt", 1)])
    with pytest.raises(MediumFaultError, match="bus-off needs a node"):
        FaultSet([MediumFault("busoff", 0x123)])


def test_fault_specs_from_the_bench_grammar():
    from hil_sim.core.faults import FaultSpec
    specs = [FaultSpec.parse(t) for t in ("delay:0x200@0.0,ms=0.5", "babble:0x000@0.002-0.003,rate_hz=2000",
                                           "drop:0x201@0.0,probability=0.5")]
    for spec in specs:                                  # both forms: the object and its medium dict
        for obj in (spec, spec.to_medium()):
            f = MediumFault.from_obj(obj)
            assert f.end_s is None or f.end_s == spec.end_s
    fs = FaultSet([specs[0].to_medium(), specs[1].to_medium(), specs[2].to_medium()])
    m = Medium(500_000, fs)
    m.enqueue(fr(0x200), 0)
    got = m.run_until(1 * MS)
    assert got[0][0] == 500_000 + bits(fr(0x200)) * NS_PER_BIT      # delayed 0.5 ms
    got = m.run_until(10 * MS)
    assert len([f for _, f in got if f.can_id == 0]) == 2            # 2 kHz for 1 ms
    kept = []
    for seed_run in range(2):
        fs = FaultSet([specs[2].to_medium()])
        kept.append([bool(fs.apply(fr(0x201, seq=i), i)) for i in range(200)])
    assert kept[0] == kept[1] and 60 < sum(kept[0]) < 140            # deterministic, about half
