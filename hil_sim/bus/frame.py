"""The server's in-memory CAN frame: what the medium arbitrates and delivers."""
from __future__ import annotations

from functools import lru_cache

from .protocol import F_ERR, F_EXT, F_FD, F_RTR


@lru_cache(maxsize=4096)      # every frame asks, for a few IDs (a sweep of extended IDs: evicted)
def arbitration_key(can_id: int, flags: int) -> int:
    """Integer whose order is CAN arbitration order (lower wins).

    The arbitration bits as transmitted, dominant = 0: standard frames
    ``ID[10:0] RTR IDE=0``, extended frames ``ID[28:18] SRR=1 IDE=1 ID[17:0] RTR``,
    left-aligned in 32 bits. So at equal base ID a standard frame beats an
    extended one, and a data frame beats a remote frame. Error frames
    overwrite any transmission and sort first (-1)."""
    if flags & F_ERR:
        return -1
    rtr = 1 if flags & F_RTR else 0
    if flags & F_EXT:
        base = (can_id >> 18) & 0x7FF
        return (base << 21) | (1 << 20) | (1 << 19) | ((can_id & 0x3FFFF) << 1) | rtr
    return ((can_id & 0x7FF) << 21) | (rtr << 20)


class BusFrame:
    """One frame on the medium: fields as on the wire plus who sent it."""

    __slots__ = ("can_id", "flags", "dlc", "data", "sender", "sender_name", "seq", "key")

    def __init__(self, can_id: int, flags: int, dlc: int, data: bytes, sender: int = 0,
                 sender_name: str = "", seq: int = 0) -> None:
        self.can_id = can_id
        self.flags = flags
        self.dlc = dlc
        self.data = data
        self.sender = sender            # connection index the server assigned
        self.sender_name = sender_name  # node name, the deterministic tie-break
        self.seq = seq                  # per-sender sequence number (FIFO per sender)
        self.key = arbitration_key(can_id, flags)

    def replace(self, **changes) -> "BusFrame":
        f = BusFrame(self.can_id, self.flags, self.dlc, self.data, self.sender, self.sender_name, self.seq)
        for k, v in changes.items():
            setattr(f, k, v)
        f.key = arbitration_key(f.can_id, f.flags)
        return f

    @property
    def is_extended(self) -> bool:
        return bool(self.flags & F_EXT)

    @property
    def is_fd(self) -> bool:
        return bool(self.flags & F_FD)

    def __repr__(self) -> str:
        ident = f"{self.can_id:08X}" if self.flags & F_EXT else f"{self.can_id:03X}"
        return f"BusFrame({ident}#{self.data.hex().upper()} from {self.sender_name or self.sender})"
