"""Frame lengths against hand-worked frames and the classic worst-case bound."""
from __future__ import annotations

import random

import can
import pytest

from hil_sim.bus.timing import (ERROR_FRAME_BITS, count_stuff_bits, crc15, frame_bits, message_bits,
                                stuffed_region, worst_case_bits)


def test_crc15_catalogue_check_value():
    # CRC-15/CAN (poly 0x4599, init 0, no reflection): check value over "123456789" is 0x059E
    bits = "".join(format(b, "08b") for b in b"123456789")
    assert crc15(bits) == 0x059E


def test_stuff_bit_rule_counts_inserted_bits():
    assert count_stuff_bits("0000") == 0
    assert count_stuff_bits("00000") == 1            # stuff bit after the 5th, even at the end
    assert count_stuff_bits("0000011111") == 2       # 00000[1] then 1 + 1111 -> 5 ones -> [0]
    assert count_stuff_bits("00000111") == 1         # 00000[1] 111: a run of only 4 ones
    assert count_stuff_bits("0101010101") == 0


def test_all_zero_standard_frame_by_hand():
    # SOF, ID, RTR, IDE, r0, DLC and CRC(=0) are 34 dominant bits: a stuff bit after bits
    # 5, 10, 15, 20, 25, 30 -> 6; + 13 tail bits (CRC del, ACK, ACK del, EOF 7, IFS 3)
    assert stuffed_region(0x000, False, 0) == "0" * 34
    assert frame_bits(0x000, False, 0) == 34 + 6 + 13


def test_id_7ff_standard_frame_by_hand():
    region = stuffed_region(0x7FF, False, 0)
    #          SOF  ID          RTR IDE r0 DLC  CRC-15
    assert region == "0" + "1" * 11 + "0" + "0" + "0" + "0000" + "010011100101111"
    # 0 11111[0] 11111[0] 1 ; 00000[1] 00 ; CRC has no run of 5 -> 3 stuff bits
    assert frame_bits(0x7FF, False, 0) == 34 + 3 + 13


def test_extended_id_zero_frame_by_hand():
    region = stuffed_region(0, True, 0)
    #   SOF + base ID (12 zeros), SRR IDE, 18-bit ID + RTR + r1 r0 + DLC (25 zeros), CRC
    assert region == "0" * 12 + "11" + "0" * 25 + "100011000010000"
    # 00000[1]00000[1]00 11 then 25 zeros -> 5 stuff bits, CRC after a stuff '1': none -> 7
    assert frame_bits(0, True, 0) == 54 + 7 + 13


def test_worst_case_formula_classic_values():
    # Davis et al. (2007): 8-byte frames at most 135 (standard) / 160 (extended) bits incl. IFS
    assert worst_case_bits(8, False) == 135
    assert worst_case_bits(8, True) == 160
    assert worst_case_bits(0, False) == 34 + 13 + 33 // 4
    assert frame_bits(0x123, False, 8, b"", worst_case=True) == 135
    assert frame_bits(0x123, False, 8, is_remote=True, worst_case=True) == worst_case_bits(0)


def test_random_frames_within_bounds():
    rng = random.Random(7)
    for _ in range(3000):
        ext = rng.random() < 0.5
        dlc = rng.randint(0, 8)
        can_id = rng.getrandbits(29 if ext else 11)
        data = bytes(rng.getrandbits(8) for _ in range(dlc))
        bits = frame_bits(can_id, ext, dlc, data)
        assert 8 * dlc + (54 if ext else 34) + 13 <= bits <= worst_case_bits(dlc, ext)


def test_remote_frame_has_no_data_field():
    assert frame_bits(0x123, False, 8, is_remote=True) == frame_bits(0x123, False, 8, b"\x00" * 8,
                                                                     is_remote=True)
    assert len(stuffed_region(0x123, False, 8, is_remote=True)) == 34


def test_message_bits_error_and_classic():
    assert message_bits(can.Message(is_error_frame=True)) == ERROR_FRAME_BITS == 17
    m = can.Message(arbitration_id=0x7FF, is_extended_id=False, dlc=0)
    assert message_bits(m) == 50


def test_fast_crc15_and_stuffing_equal_the_bitwise_definitions():
    """The table-driven CRC-15 and the run-based stuff count are equal to the
    bit-by-bit definitions on random and run-heavy bit strings."""
    import random

    from hil_sim.bus import timing as T

    def stuff_bitwise(bits):
        stuffed, run, last = 0, 0, ""
        for b in bits:
            if b == last:
                run += 1
            else:
                last, run = b, 1
            if run == 5:
                stuffed += 1
                last, run = ("1" if b == "0" else "0"), 1
        return stuffed

    rng = random.Random(7)
    for _ in range(3000):
        alphabet = rng.choice(["01", "0001", "0111", "0000001"])
        bits = "".join(rng.choice(alphabet) for _ in range(rng.randint(1, 140)))
        assert T.crc15(bits) == T._crc15_bitwise(bits)
        assert T.count_stuff_bits(bits) == stuff_bitwise(bits)


def test_table_driven_frame_bits_equal_the_string_definition():
    """frame_bits (header cache, byte-wise CRC and stuffing tables) equals the length of the
    bit string stuffed_region spells out plus its stuff bits and the tail, on random and
    run-heavy frames of both formats, remote frames and short data."""
    from hil_sim.bus.timing import TAIL_BITS

    rng = random.Random(11)
    for _ in range(5000):
        ext = rng.random() < 0.5
        can_id = rng.choice([0, (1 << (29 if ext else 11)) - 1, rng.getrandbits(29 if ext else 11)])
        dlc = rng.randint(0, 15)
        data = bytes(rng.choice([0x00, 0xFF, 0x0F, 0xF0, 0x1F, 0xF8, rng.getrandbits(8)])
                     for _ in range(rng.randint(0, 8)))
        rtr = rng.random() < 0.1
        region = stuffed_region(can_id, ext, dlc, data, rtr)
        assert frame_bits(can_id, ext, dlc, data, rtr) == len(region) + count_stuff_bits(region) + TAIL_BITS


def test_the_compiled_exact_length_is_the_python_one_and_the_in_process_medium_uses_it(monkeypatch):
    """`hil_sim.bus.timing_compiled`: the compiled exact length equals `exact_frame_bits` on random
    frames of both formats, remote frames and payloads of another length than the DLC; a medium
    of a numba host takes it once asked (the in-process server asks at its first tick) and queues
    the same bit lengths with it; ``HILSIM_BUS_COMPILED=0``, or no host declaration, keeps the
    Python form."""
    import random

    pytest.importorskip("numba")
    from hil_sim.bus.frame import BusFrame
    from hil_sim.bus.medium import Medium
    from hil_sim.bus.protocol import F_EXT, F_RTR
    from hil_sim.bus.timing import exact_frame_bits
    from hil_sim.bus.timing_compiled import compiled_frame_bits

    kernel = compiled_frame_bits(True)
    assert kernel is not None
    rng = random.Random(7)
    frames = []
    for _ in range(3000):
        ext = rng.random() < 0.4
        dlc = rng.randrange(16)
        flags = (F_EXT if ext else 0) | (F_RTR if rng.random() < 0.1 else 0)
        data = bytes(rng.choice((0, 0xFF, rng.randrange(256))) for _ in range(rng.choice((dlc, min(dlc, 8), 3))))
        frames.append((rng.randrange((0x1FFFFFFF if ext else 0x7FF) + 1), flags, dlc, data))
    for can_id, flags, dlc, data in frames:
        assert kernel(can_id, flags, dlc, data) == exact_frame_bits(can_id, bool(flags & F_EXT), dlc, data,
                                                                    bool(flags & F_RTR)), (can_id, flags, dlc, data)
    from hil_sim.core.numba_jit import set_numba_host

    queued = []
    old = set_numba_host(True)              # the in-process bench's declaration
    try:
        mediums = [Medium(bitrate=500_000), Medium(bitrate=500_000)]
        assert all(m.use_compiled_bits() for m in mediums)
    finally:
        set_numba_host(old)
    for compiled, m in zip((False, True), mediums):
        if not compiled:
            m._compiled_bits = None
        for i, (can_id, flags, dlc, data) in enumerate(frames[:200]):
            m.enqueue(BusFrame(can_id, flags, min(dlc, 8), data[:8], 1, "n", i), 1000 * i)
        queued.append(sorted((t, n, bits) for t, n, _f, bits in m._arrivals))
    assert queued[0] == queued[1]
    set_numba_host(False)                   # no host declaration: the Python form
    try:
        assert Medium(bitrate=500_000).use_compiled_bits() is False
        monkeypatch.setenv("HILSIM_BUS_COMPILED", "0")
        set_numba_host(True)
        assert compiled_frame_bits() is None and Medium(bitrate=500_000).use_compiled_bits() is False
    finally:
        set_numba_host(old)
