"""AUTOSAR E2E profile 1 (P01) protection for CAN payloads.

Layout used on the bench (docs/design.md §4 "DBC conventions", E2E header at offset 0):

- byte 0: CRC-8 SAE J1850 (polynomial 0x1D) over the data ID and the payload,
- byte 1, low nibble: alive counter 0..14 (15 is invalid in P01),
- data ID mode DATAID_BOTH: low byte then high byte of the 16-bit data ID enter
  the CRC before payload bytes 1..n-1 (the CRC byte itself is excluded).

P01 chains the AUTOSAR ``Crc_CalculateCRC8`` calls so that the net checksum is
the J1850 polynomial with start value 0x00 and no final XOR over
``[id_lo, id_hi, data[1:]]``; the stock CRC-8/SAE-J1850 (start 0xFF, final XOR
0xFF, check value 0x4B) is `crc8_sae_j1850`. The profile-1 CRC itself is
computed by the ``autosar-e2e`` package, so any standard P01 checker agrees.

The receiver side follows ``E2E_P01Check``: it classifies each received frame
against the last valid counter (`E2eStatus`).
"""
from __future__ import annotations

import enum

from crccheck.crc import Crc8SaeJ1850
from e2e.p01 import e2e_p01_check, e2e_p01_protect

COUNTER_MODULUS = 15          # P01 alive counter runs 0..14
COUNTER_MASK = 0x0F


def crc8_sae_j1850(data: bytes, initvalue: int | None = None) -> int:
    """Plain CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF); check value 0x4B."""
    if initvalue is None:
        return Crc8SaeJ1850.calc(data)
    return Crc8SaeJ1850.calc(data, initvalue=initvalue)


def p01_crc(data: bytes, data_id: int) -> int:
    """The profile-1 CRC of ``data`` (byte 0 ignored) for ``data_id``, DATAID_BOTH.

    Computed independently of the autosar-e2e package with crccheck: J1850 with
    start 0x00, and the final XOR undone (see module docstring)."""
    body = bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)) + bytes(data[1:])
    return crc8_sae_j1850(body, initvalue=0x00) ^ 0xFF


class E2eStatus(enum.Enum):
    """Result of one `E2eChecker.check` (names after AUTOSAR E2E_P01CheckStatusType)."""

    OK = "ok"                         # counter advanced by exactly one
    OK_SOME_LOST = "ok_some_lost"     # advanced by 2..max_delta_counter: frames lost, data usable
    INITIAL = "initial"               # first valid frame after start or reset
    REPEATED = "repeated"             # same counter as the last valid frame
    WRONG_SEQUENCE = "wrong_sequence"  # jump larger than max_delta_counter (resynchronises)
    WRONG_CRC = "wrong_crc"           # CRC mismatch, bad counter value or short frame
    NO_NEW_DATA = "no_new_data"       # check called without a frame

    @property
    def data_usable(self) -> bool:
        """True when the frame's payload may be used."""
        return self is E2E_OK or self is E2E_OK_SOME_LOST or self is E2E_INITIAL


# the members as module constants, for every reader of check results (RX supervision too): an
# attribute of an Enum class is looked up through the enum metaclass's __getattr__ hook (Python
# 3.11: ~0.4 us), and these are read for every received frame
E2E_OK, E2E_OK_SOME_LOST, E2E_INITIAL = E2eStatus.OK, E2eStatus.OK_SOME_LOST, E2eStatus.INITIAL
E2E_REPEATED, E2E_WRONG_SEQUENCE, E2E_WRONG_CRC = E2eStatus.REPEATED, E2eStatus.WRONG_SEQUENCE, E2eStatus.WRONG_CRC
E2E_NO_NEW_DATA = E2eStatus.NO_NEW_DATA


def read_counter(data: bytes) -> int:
    """The P01 alive counter (low nibble of byte 1)."""
    return data[1] & COUNTER_MASK


class SequenceTracker:
    """Alive-counter sequence check shared by E2E P01 and plain status counters.

    ``modulus`` is the number of counter values (15 for P01, 16 for a 4-bit
    rolling counter). ``max_delta`` is the largest accepted jump (1 = no loss
    tolerated). Call `classify` only with frames whose integrity was checked.
    """

    __slots__ = ("modulus", "max_delta", "last", "lost")

    def __init__(self, modulus: int, max_delta: int = 1) -> None:
        if not 1 <= max_delta < modulus:
            raise ValueError(f"max_delta_counter {max_delta}: expected 1..{modulus - 1}")
        self.modulus = modulus
        self.max_delta = max_delta
        self.last: int | None = None
        self.lost = 0            # frames lost in the last OK_SOME_LOST jump

    def reset(self) -> None:
        self.last = None
        self.lost = 0

    def classify(self, counter: int) -> E2eStatus:
        last = self.last
        self.lost = 0
        if last is None:
            self.last = counter
            return E2E_INITIAL
        delta = (counter - last) % self.modulus
        if delta == 0:
            return E2E_REPEATED
        self.last = counter       # accepted or resynchronised on this counter
        if delta == 1:
            return E2E_OK
        if delta <= self.max_delta:
            self.lost = delta - 1
            return E2E_OK_SOME_LOST
        return E2E_WRONG_SEQUENCE


class E2eProtector:
    """Sender side: writes the alive counter and the CRC into a payload in place.

    The first protected frame carries counter 0, then 1..14, 0, ... The high
    nibble of byte 1 (a signal in our DBC) is preserved.
    """

    __slots__ = ("data_id", "counter")

    def __init__(self, data_id: int, first_counter: int = 0) -> None:
        if not 0 <= data_id <= 0xFFFF:
            raise ValueError(f"E2E data ID {data_id}: expected 0..65535")
        self.data_id = data_id
        self.counter = first_counter % COUNTER_MODULUS

    def protect(self, data: bytearray) -> bytearray:
        """Fill counter and CRC of ``data`` (len >= 2) in place; returns ``data``."""
        # = e2e_p01_protect(data, data_id, data_id_mode=E2E_P01_DATAID_BOTH, increment_counter=False)
        # with the counter in place; called with the defaults (DATAID_BOTH, increment the counter
        # first, mod 15) from the counter before, as keyword arguments cost that C function more
        # than its CRC (the same bytes: tests/ecu_runtime/test_e2e.py)
        counter = self.counter
        data[1] = (data[1] & 0xF0) | (counter + COUNTER_MODULUS - 1) % COUNTER_MODULUS
        e2e_p01_protect(data, self.data_id)
        self.counter = (counter + 1) % COUNTER_MODULUS
        return data


class E2eChecker:
    """Receiver side of P01 for one data ID (``E2E_P01Check``).

    ``max_delta_counter`` is the largest counter jump still accepted as
    `E2eStatus.OK_SOME_LOST` (AUTOSAR MaxDeltaCounterInit); 1 tolerates no loss.
    A `E2eStatus.WRONG_SEQUENCE` resynchronises on the received counter, so the
    next consecutive frame is OK again. Never raises on malformed frames.
    """

    __slots__ = ("data_id", "_seq")

    def __init__(self, data_id: int, max_delta_counter: int = 2) -> None:
        if not 0 <= data_id <= 0xFFFF:
            raise ValueError(f"E2E data ID {data_id}: expected 0..65535")
        self.data_id = data_id
        self._seq = SequenceTracker(COUNTER_MODULUS, max_delta_counter)

    @property
    def last_counter(self) -> int | None:
        return self._seq.last

    @property
    def lost(self) -> int:
        """Frames lost according to the last OK_SOME_LOST result."""
        return self._seq.lost

    def reset(self) -> None:
        """Forget the counter history; the next valid frame is INITIAL."""
        self._seq.reset()

    def check(self, data: bytes | bytearray | None) -> E2eStatus:
        """Classify one received payload (``None``: nothing received this cycle)."""
        if data is None:
            return E2E_NO_NEW_DATA
        if len(data) < 2:
            return E2E_WRONG_CRC
        if not isinstance(data, bytearray):
            data = bytearray(data)
        if not e2e_p01_check(data, self.data_id):          # data_id_mode: DATAID_BOTH, the default
            return E2E_WRONG_CRC
        counter = data[1] & COUNTER_MASK
        if counter >= COUNTER_MODULUS:      # 15 is never sent by a P01 sender
            return E2E_WRONG_CRC
        return self._seq.classify(counter)
