"""One connection of the bus server: who the client is, its filters and its outgoing queue."""
from __future__ import annotations

import socket

from . import protocol as P


class Peer:
    """A connected client as the server sees it.

    ``chunks`` are encoded records not yet handed to the kernel; ``head`` is the
    unsent rest of the last partial write. :meth:`write` never blocks. ``lane``: an
    in-process link (hil_sim/bus/local.py) whose ``chunks`` also hold frames as tuples
    ``(timestamp_s, id, flags, dlc, sender, data)``, handed over as they are."""

    __slots__ = ("sock", "fd", "cid", "node", "role", "clocked", "monitor", "lossless", "receive_own",
                 "filters", "reader", "chunks", "head", "blocked", "overruns", "rx_frames", "tx_frames",
                 "seq", "hello", "pid", "wreg", "trusted", "uid", "hello_deadline", "limit", "hard",
                 "side_bytes", "lane")

    def __init__(self, sock: socket.socket, cid: int) -> None:
        self.sock = sock
        self.fd = sock.fileno()
        self.cid = cid
        self.node = f"conn-{cid}"
        self.role = "participant"
        self.clocked = self.monitor = self.lossless = self.receive_own = False
        self.filters: list | None = None      # [(can_id, can_mask, extended or None)], python-can semantics
        self.reader = P.RecordReader(strict=False, limits=P.CLIENT_LIMITS)
        self.chunks: list[bytes] = []
        self.head: memoryview | None = None
        self.blocked = False                  # the kernel buffer was full at the last write
        self.overruns = self.rx_frames = self.tx_frames = self.seq = 0
        self.hello = False
        self.pid = None
        self.wreg = False                     # registered for EVENT_WRITE
        self.trusted = False                  # presented the channel's control token
        self.uid = -1                         # the peer's uid (SO_PEERCRED)
        self.hello_deadline = float("inf")
        self.limit = self.hard = 10_000       # queue limit (records) and hard limit of a lossless client
        self.side_bytes = 0                   # bytes of records other than frames in ``chunks``
        self.lane = False                     # an in-process link's structured lane (see the class)

    def matches(self, can_id: int, flags: int) -> bool:
        """Whether a frame passes this client's filters (``filters`` must not be None)."""
        ext = bool(flags & P.F_EXT)
        for fid, mask, fext in self.filters:
            if (can_id ^ fid) & mask == 0 and (fext is None or fext == ext):
                return True
        return False

    @property
    def queued(self) -> int:
        return len(self.chunks) + (1 if self.head is not None else 0)

    def write(self) -> bool:
        """Hand queued records to the kernel; True when all went, False when the socket is full.

        Raises OSError when the peer is gone."""
        if self.lane:                          # in-process: the records and frame tuples as they are
            if self.chunks:
                chunks, self.chunks = self.chunks, []
                self.side_bytes = 0
                self.sock.send_items(chunks)
            return True
        while self.head is not None or self.chunks:
            if self.head is None:
                chunks = self.chunks
                data = b"".join(chunks) if len(chunks) > 1 else chunks[0]
                self.chunks = []
                self.side_bytes = 0
            else:
                data = self.head
            try:
                n = self.sock.send(data)
            except (BlockingIOError, InterruptedError):
                n = 0
            if n == len(data):
                self.head = None
                continue
            self.head = memoryview(data)[n:]
            self.blocked = True
            return False
        self.blocked = False
        return True

    def info(self) -> dict:
        return {"id": self.cid, "node": self.node, "role": self.role, "clocked": self.clocked,
                "monitor": self.monitor, "lossless": self.lossless, "pid": self.pid,
                "control": self.trusted,
                "rx_frames": self.rx_frames, "tx_frames": self.tx_frames, "overruns": self.overruns,
                "queued": self.queued}
