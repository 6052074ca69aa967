"""E2E profile 1: published check values, a hand-worked frame, sender and checker."""
from __future__ import annotations

import pytest
from e2e.p01 import e2e_p01_check

from hil_sim.core.e2e import (E2eChecker, E2eProtector, E2eStatus, crc8_sae_j1850, p01_crc,
                            read_counter)


def test_crc8_sae_j1850_check_value():
    # CRC catalogue (reveng) CRC-8/SAE-J1850: poly 0x1D init 0xFF xorout 0xFF, check 0x4B
    assert crc8_sae_j1850(b"123456789") == 0x4B


def test_autosar_crc8_sample_values():
    # AUTOSAR SWS CRC Library, Crc_CalculateCRC8 examples (SAE J1850)
    assert crc8_sae_j1850(bytes(4)) == 0x59
    assert crc8_sae_j1850(bytes([0xF2, 0x01, 0x83])) == 0x37
    assert crc8_sae_j1850(bytes([0x0F, 0xAA, 0x00, 0x55])) == 0x79
    assert crc8_sae_j1850(bytes([0xFF] * 4)) == 0x74


def test_hand_worked_p01_frame():
    """APP_Pedal, data ID 176 = 0x00B0, counter 1, PedalPosition raw 1000 (100.0 %).

    Frame before protection: [CRC, 0x01, 0xE8, 0x03]. P01 (DATAID_BOTH) feeds
    [0xB0 (ID low), 0x00 (ID high), 0x01, 0xE8, 0x03] through CRC-8 poly 0x1D
    with net start value 0x00 and no final XOR. Bit by bit, the first byte:
      crc = 0x00 ^ 0xB0 = 1011 0000
      shift out 1 -> 0110 0000 ^ 0001 1101 = 0111 1101
      shift out 0 -> 1111 1010
      shift out 1 -> 1111 0100 ^ 0x1D     = 1110 1001
      shift out 1 -> 1101 0010 ^ 0x1D     = 1100 1111
      shift out 1 -> 1001 1110 ^ 0x1D     = 1000 0011
      shift out 1 -> 0000 0110 ^ 0x1D     = 0001 1011
      shift out 0 -> 0011 0110
      shift out 0 -> 0110 1100 = 0x6C
    Likewise per byte: 0x6C ^ 0x00 -> 0x08; 0x08 ^ 0x01 -> 0xF5;
    0xF5 ^ 0xE8 -> 0x4C; 0x4C ^ 0x03 -> 0xA8. So the frame is A8 01 E8 03.
    """
    def step(crc, byte):
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        return crc

    trail = [0x00]
    for b in (0xB0, 0x00, 0x01, 0xE8, 0x03):
        trail.append(step(trail[-1], b))
    assert trail == [0x00, 0x6C, 0x08, 0xF5, 0x4C, 0xA8]

    data = bytearray([0x00, 0x00, 0xE8, 0x03])
    prot = E2eProtector(176, first_counter=1)
    prot.protect(data)
    assert bytes(data) == bytes([0xA8, 0x01, 0xE8, 0x03])
    assert p01_crc(data, 176) == 0xA8                 # crccheck-based cross-check
    assert e2e_p01_check(bytearray(data), 176)        # the reference library agrees


def test_protector_counter_wraps_and_keeps_high_nibble():
    prot = E2eProtector(0x123)
    seen = []
    for _ in range(17):
        d = bytearray(8)
        d[1] = 0x50                      # a signal in the high nibble
        prot.protect(d)
        assert d[1] >> 4 == 0x5
        assert e2e_p01_check(d, 0x123)
        seen.append(read_counter(d))
    assert seen == list(range(15)) + [0, 1]


def _frames(data_id, n, first=0):
    prot = E2eProtector(data_id, first_counter=first)
    out = []
    for i in range(n):
        d = bytearray(6)
        d[2] = i & 0xFF
        out.append(bytes(prot.protect(d)))
    return out


def test_checker_statuses():
    f = _frames(42, 20)
    chk = E2eChecker(42, max_delta_counter=3)
    assert chk.check(None) is E2eStatus.NO_NEW_DATA
    assert chk.check(f[0]) is E2eStatus.INITIAL
    assert chk.check(f[1]) is E2eStatus.OK
    assert chk.check(f[1]) is E2eStatus.REPEATED
    assert chk.check(f[3]) is E2eStatus.OK_SOME_LOST and chk.lost == 1
    assert chk.check(f[6]) is E2eStatus.OK_SOME_LOST and chk.lost == 2
    assert chk.check(f[11]) is E2eStatus.WRONG_SEQUENCE   # jump of 5 > 3
    assert chk.check(f[12]) is E2eStatus.OK                # resynchronised
    bad = bytearray(f[13])
    bad[3] ^= 0x01
    assert chk.check(bytes(bad)) is E2eStatus.WRONG_CRC
    assert chk.check(f[13]) is E2eStatus.OK                # a bad frame does not move the counter
    assert chk.check(f[14]) is E2eStatus.OK                # counter 14
    assert chk.check(f[15]) is E2eStatus.OK                # wraps 14 -> 0


def test_checker_rejects_other_data_id_short_frames_and_counter_15():
    f = _frames(42, 1)
    assert E2eChecker(43).check(f[0]) is E2eStatus.WRONG_CRC      # masquerade
    assert E2eChecker(42).check(b"\x00") is E2eStatus.WRONG_CRC
    d = bytearray(6)
    d[1] = 0x0F
    from e2e.p01 import e2e_p01_protect
    e2e_p01_protect(d, 42, increment_counter=False)
    assert E2eChecker(42).check(d) is E2eStatus.WRONG_CRC


def test_invalid_parameters():
    with pytest.raises(ValueError):
        E2eProtector(70000)
    with pytest.raises(ValueError):
        E2eChecker(1, max_delta_counter=15)


def test_protector_and_checker_equal_the_keyword_calls():
    """`E2eProtector` calls the package with its defaults from the counter before (cheaper than
    keyword arguments): the same bytes as ``increment_counter=False`` with the counter in
    place, for every counter, length and data ID; the checker's default mode is DATAID_BOTH."""
    import random

    from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_protect

    rng = random.Random(5)
    for _ in range(3000):
        data_id = rng.randrange(0x10000)
        payload = bytearray(rng.randrange(256) for _ in range(rng.randint(2, 8)))
        prot = E2eProtector(data_id, first_counter=rng.randrange(15))
        for _ in range(2):
            counter = prot.counter
            ref = bytearray(payload)
            ref[1] = (ref[1] & 0xF0) | counter
            e2e_p01_protect(ref, data_id, data_id_mode=E2E_P01_DATAID_BOTH, increment_counter=False)
            got = prot.protect(bytearray(payload))
            assert got == ref and prot.counter == (counter + 1) % 15
            assert e2e_p01_check(got, data_id, data_id_mode=E2E_P01_DATAID_BOTH)
            noise = bytearray(got)
            noise[rng.randrange(len(noise))] ^= 1 << rng.randrange(8)
            assert e2e_p01_check(noise, data_id) == e2e_p01_check(noise, data_id,
                                                                  data_id_mode=E2E_P01_DATAID_BOTH)
