"""CAN frame length in bits, for bus timing and bus-load computation.

Implements the CAN 2.0 (ISO 11898-1) frame layout bit by bit:

* stuffed part: SOF, arbitration field (11-bit ID + RTR, or 11-bit base ID +
  SRR + IDE + 18-bit extension + RTR), control field (IDE/r1, r0, 4-bit DLC),
  data field (8n bits, absent in remote frames) and the CRC-15 sequence
  (generator x^15+x^14+x^10+x^8+x^7+x^4+x^3+1 = 0x4599, computed on the real
  bits); after five equal bits a stuff bit of opposite level is inserted, and
  stuff bits count towards the next run;
* unstuffed tail: CRC delimiter, ACK slot, ACK delimiter, 7-bit EOF and the
  3-bit intermission (IFS), 13 bits.

``stuffed_region``, ``count_stuff_bits`` and ``crc15`` spell this out on
strings of '0'/'1' (the reference definitions); ``frame_bits`` computes the
same length without building the string: the header's stuffing state and CRC
register are cached per identifier and DLC, then data and CRC go through a
CRC-15 table and a stuffing table a byte at a time (equal; tested).

``worst_case_bits`` is the classic bound (Davis, Burns, Bril, Lukkien 2007):
``8n + g + 13 + floor((g + 8n - 1) / 4)`` with g = 34 (standard) or 54
(extended), including the 3 IFS bits.

Error frames: 6-bit error flag + 8-bit error delimiter + 3-bit IFS = 17 bits
(up to 6 more bits of superposed error flags in the worst case: 23).

CAN FD (approximate, documented): arbitration phase as a classic frame with
the FD control bits, data phase of 8n bits plus CRC-17/21 and stuff-count
bits, worst-case stuffing of the data phase, all at the nominal bitrate
(the data-phase bitrate switch is not modelled).
"""
from __future__ import annotations

import re
from functools import lru_cache

CRC15_POLY = 0x4599
TAIL_BITS = 13            # CRC delimiter 1 + ACK slot 1 + ACK delimiter 1 + EOF 7 + IFS 3
ERROR_FRAME_BITS = 17     # error flag 6 + error delimiter 8 + IFS 3
ERROR_FRAME_WORST_BITS = 23


def _crc15_bitwise(bits: str, crc: int = 0) -> int:
    for b in bits:
        nxt = (b == "1") ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= CRC15_POLY
    return crc


# byte-wise table: the CRC register after shifting in 8 bits whose XOR with the
# register's top byte is i (standard MSB-first table method)
_CRC15_TABLE = tuple(_crc15_bitwise(format(i, "08b"), 0) for i in range(256))


def crc15(bits: str) -> int:
    """CAN CRC-15 over a string of '0'/'1' characters (SOF up to the end of data).

    The leading len % 8 bits go bit by bit, the rest a byte at a time through a
    table; equal to the bitwise definition (tested)."""
    head = len(bits) % 8
    crc = _crc15_bitwise(bits[:head]) if head else 0
    table = _CRC15_TABLE
    for i in range(head, len(bits), 8):
        byte = int(bits[i:i + 8], 2)
        crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ byte) & 0xFF]
    return crc


_RUNS = re.compile(r"0+|1+")


def count_stuff_bits(bits: str) -> int:
    """Number of stuff bits a CAN transmitter inserts into ``bits``.

    A stuff bit follows every run of five equal bits (counting stuff bits
    themselves), including a run that ends on the last bit. Computed per run of
    equal bits: a run of L bits gets L // 5 stuff bits, and a stuff bit that ends
    a run has the level of the next run, so it counts as that run's first bit."""
    stuffed = 0
    carry = 0
    for m in _RUNS.finditer(bits):
        eff = m.end() - m.start() + carry
        k = eff // 5
        stuffed += k
        carry = 1 if k and eff % 5 == 0 else 0
    return stuffed


def stuffed_region(arbitration_id: int, is_extended: bool, dlc: int, data: bytes = b"",
                   is_remote: bool = False) -> str:
    """The bits from SOF through the CRC sequence, before stuffing, as '0'/'1'."""
    n = 0 if is_remote else min(dlc, 8)
    payload = bytes(data[:n]).ljust(n, b"\x00")
    rtr = "1" if is_remote else "0"
    if is_extended:
        base = (arbitration_id >> 18) & 0x7FF
        ext = arbitration_id & 0x3FFFF
        head = "0" + format(base, "011b") + "11" + format(ext, "018b") + rtr + "00"
    else:
        head = "0" + format(arbitration_id & 0x7FF, "011b") + rtr + "00"
    head += format(dlc & 0xF, "04b")
    if n:
        head += format(int.from_bytes(payload, "big"), f"0{8 * n}b")
    return head + format(crc15(head), "015b")


def worst_case_bits(dlc: int, extended: bool = False) -> int:
    """Classic worst-case length of a data frame with ``dlc`` bytes, including IFS."""
    n = min(dlc, 8)
    g = 54 if extended else 34
    return 8 * n + g + TAIL_BITS + (g + 8 * n - 1) // 4


def fd_frame_bits(is_extended: bool, length: int) -> int:
    """Approximate CAN FD frame length at one bitrate (see module docstring)."""
    n = min(length, 64)
    arb = 1 + (32 if is_extended else 12) + 1 + 1 + 1 + 1 + 1 + 4  # SOF, ID(+SRR/IDE), RRS, IDE, FDF, res, BRS, ESI, DLC
    crc = 17 if n <= 16 else 21
    data_phase = 8 * n + 4 + crc                  # data, stuff count + parity, CRC
    stuffed = arb + (arb - 1) // 4 + data_phase + (data_phase + 3) // 4  # fixed stuff bits in the CRC field
    return stuffed + 2 + 7 + 3 + 1                # CRC/ACK delimiters, EOF, IFS, ACK slot


# ------------------------------------------------------------------ fast exact length
# A stuffing state is the level of the last bit sent (stuff bits included) and the length of
# its run, 0..4 (a fifth equal bit is followed at once by a stuff bit, which starts a run of
# 1); index ``level * 5 + run``. Before SOF: level 1 (the idle bus), run 0, so the first bit
# starts a run whatever its level.
_STUFF_START = 5


def _stuff_bits_step(state: int, value: int, width: int) -> tuple[int, int]:
    """(state after, stuff bits inserted) sending the ``width`` bits of ``value``, MSB first."""
    level, run = divmod(state, 5)
    stuffed = 0
    for i in range(width - 1, -1, -1):
        b = (value >> i) & 1
        if b == level:
            run += 1
        else:
            level, run = b, 1
        if run == 5:
            stuffed += 1
            level, run = 1 - b, 1
    return level * 5 + run, stuffed


def _stuff_table(width: int) -> tuple[int, ...]:
    """``table[state << width | value]`` = new state << 2 | stuff bits, for ``width``-bit values."""
    table = []
    for state in range(10):
        for value in range(1 << width):
            new_state, stuffed = _stuff_bits_step(state, value, width)
            table.append(new_state << 2 | stuffed)   # at most 2 stuff bits in 8 bits
    return tuple(table)


_STUFF8 = _stuff_table(8)   # a data byte, the CRC's top 8 bits
_STUFF7 = _stuff_table(7)   # the CRC's low 7 bits
# the same tables split for the hot loop: the state after a byte, premultiplied (state << 8,
# the next byte's table row), and the stuff bits it inserted
_NEXT8 = tuple((step >> 2) << 8 for step in _STUFF8)
_COUNT8 = tuple(step & 3 for step in _STUFF8)
_COUNT7 = tuple(step & 3 for step in _STUFF7)


@lru_cache(maxsize=4096)
def _header_state(arbitration_id: int, is_extended: bool, dlc: int, is_remote: bool) -> tuple[int, int, int, int]:
    """(stuffing state, stuff bits, CRC register, bit count) after SOF, arbitration and control
    fields: the part of a frame fixed by its identifier and DLC."""
    rtr = 1 if is_remote else 0
    if is_extended:
        base = (arbitration_id >> 18) & 0x7FF
        ext = arbitration_id & 0x3FFFF
        # SOF 0, base ID, SRR 1, IDE 1, 18-bit ID, RTR, r1 0, r0 0, DLC
        head, width = (((base << 2 | 0b11) << 18 | ext) << 3 | rtr << 2) << 4 | (dlc & 0xF), 39
    else:
        # SOF 0, ID, RTR, IDE 0, r0 0, DLC
        head, width = ((arbitration_id & 0x7FF) << 3 | rtr << 2) << 4 | (dlc & 0xF), 19
    state, stuffed = _stuff_bits_step(_STUFF_START, head, width)
    return state, stuffed, _crc15_bitwise(format(head, f"0{width}b")), width


def exact_frame_bits(arbitration_id: int, is_extended: bool, dlc: int, data, is_remote: bool) -> int:
    """:func:`frame_bits` with exact stuffing, for arguments already of the right types (int,
    bool, bytes-like; no conversion): header from the cache, then data and CRC a byte at a time
    (``row``: the stuffing state times 256, the row of `_NEXT8` / `_COUNT8` for the next byte)."""
    state, stuffed, crc, nbits = _header_state(arbitration_id, is_extended, dlc, is_remote)
    n = 0 if is_remote else (dlc if dlc < 8 else 8)
    row = state << 8
    if n:
        payload = data if len(data) == n else data[:n]
        if len(payload) < n:
            payload = bytes(payload).ljust(n, b"\x00")
        crc_table, nxt, count = _CRC15_TABLE, _NEXT8, _COUNT8
        for byte in payload:
            crc = ((crc << 8) & 0x7FFF) ^ crc_table[((crc >> 7) ^ byte) & 0xFF]
            i = row | byte
            stuffed += count[i]
            row = nxt[i]
    i = row | crc >> 7                      # the CRC's top 8 bits, then its low 7
    return nbits + 8 * n + 15 + TAIL_BITS + stuffed + _COUNT8[i] + _COUNT7[_NEXT8[i] >> 1 | (crc & 0x7F)]


def frame_bits(arbitration_id: int, is_extended: bool, dlc: int, data: bytes = b"",
               is_remote: bool = False, worst_case: bool = False) -> int:
    """Length on the wire, in bits, of one classic CAN frame including the 3 IFS bits.

    Exact stuffing on the real bits (CRC-15 computed) unless ``worst_case``.
    ``data`` shorter than ``min(dlc, 8)`` is padded with zero bytes."""
    if worst_case:
        return worst_case_bits(0 if is_remote else dlc, is_extended)
    return exact_frame_bits(int(arbitration_id), bool(is_extended), int(dlc), bytes(data), bool(is_remote))


def bits_on_wire(arbitration_id: int, is_extended: bool, dlc: int, data: bytes = b"", *,
                 is_remote: bool = False, is_error: bool = False, is_fd: bool = False,
                 worst_case: bool = False) -> int:
    """Length on the wire, in bits, of one frame of any kind, the 3 IFS bits included:
    an error frame, a CAN FD frame (approximate, see the module docstring) or a classic
    frame (:func:`frame_bits`)."""
    if is_error:
        return ERROR_FRAME_WORST_BITS if worst_case else ERROR_FRAME_BITS
    if is_fd:
        return fd_frame_bits(is_extended, len(data))
    return frame_bits(arbitration_id, is_extended, dlc, data, is_remote, worst_case)


def message_bits(msg, worst_case: bool = False) -> int:
    """:func:`bits_on_wire` of a ``can.Message``."""
    return bits_on_wire(msg.arbitration_id, msg.is_extended_id, msg.dlc, bytes(msg.data),
                        is_remote=msg.is_remote_frame, is_error=msg.is_error_frame, is_fd=msg.is_fd,
                        worst_case=worst_case)

