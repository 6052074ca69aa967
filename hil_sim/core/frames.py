"""CAN frame basics shared by the bus, the recorder, replay and the can-utils tools.

SocketCAN's 32-bit ``can_id`` word (identifier plus the flags ``0x80000000``
extended, ``0x40000000`` remote, ``0x20000000`` error), the CAN FD length table,
and `IdFilter`: candump's ``ID:MASK`` / ``ID~MASK`` filter on that word (an
8-digit ID is extended: the EFF flag joins the ID).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import can

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_SFF_MASK = 0x000007FF
CAN_EFF_MASK = 0x1FFFFFFF
CAN_ERR_MASK = 0x1FFFFFFF
CAN_ERR_BUSERROR = 0x00000080

# CAN FD data length of each DLC code 0..15 (ISO 11898-1)
CANFD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

ID_FILTER_SYNTAX = "ID:MASK or ID~MASK (hex, 1..8 digits; 8-digit ID = extended), e.g. 100:7F0"

_HEX = re.compile(r"^[0-9A-Fa-f]{1,8}$")


def error_class(msg: can.Message) -> int:
    """Error class bits of an error frame; an error frame without class bits
    counts as a bus error (0x080), as python-can's own log writer writes it."""
    cls = (msg.arbitration_id or 0) & CAN_ERR_MASK
    return cls or CAN_ERR_BUSERROR


def can_id_word(msg: can.Message) -> int:
    """SocketCAN's 32-bit ``can_id`` of ``msg``: identifier plus EFF/RTR/ERR flags."""
    if msg.is_error_frame:
        return CAN_ERR_FLAG | error_class(msg)
    if msg.is_extended_id:
        word = CAN_EFF_FLAG | (msg.arbitration_id & CAN_EFF_MASK)
    else:
        word = msg.arbitration_id & CAN_SFF_MASK
    if msg.is_remote_frame:
        word |= CAN_RTR_FLAG
    return word


@dataclass(frozen=True)
class IdFilter:
    """Frames pass when ``(word & mask) == (can_id & mask)`` (``inverse``: when not)."""

    can_id: int          # 32-bit word, flags included (EFF flag set for 8-digit IDs)
    mask: int            # 32-bit mask (the error flag is never part of it)
    inverse: bool = False

    @classmethod
    def parse(cls, text: str) -> "IdFilter":
        """``ID:MASK`` or ``ID~MASK``; ValueError (one line) for anything else."""
        sep = ":" if ":" in text else "~" if "~" in text else None
        if sep is None:
            raise ValueError(f"bad filter {text!r}: expected {ID_FILTER_SYNTAX}")
        ident, _, mask = text.partition(sep)
        for part, what in ((ident, "ID"), (mask, "mask")):
            if not _HEX.match(part):
                raise ValueError(f"bad filter {text!r}: {what} {part!r} is not 1..8 hex digits; "
                                 f"expected {ID_FILTER_SYNTAX}")
        can_id = int(ident, 16)
        if len(ident) == 8 and not can_id & CAN_ERR_FLAG:
            can_id |= CAN_EFF_FLAG
        return cls(can_id, int(mask, 16) & ~CAN_ERR_FLAG, inverse=(sep == "~"))

    def match(self, word: int) -> bool:
        """Does the ``can_id`` word (`can_id_word`) pass?"""
        hit = (word & self.mask) == (self.can_id & self.mask)
        return not hit if self.inverse else hit

    def accepts(self, msg: can.Message) -> bool:
        """Does the frame pass?"""
        return self.match(can_id_word(msg))
