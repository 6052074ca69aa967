"""Client sessions of the bus server: reading each connection, and its bounded queue out.

`SessionMixin` (a part of `hil_sim.bus.server.BusServer`): the bytes a client sends are
read and handed to the record handler (`_read`, `_feed`); what goes to a client waits in
its queue (`Peer.chunks`) within ``max_queue`` records (shared so that all clients stay
within ``max_total_queue``, `_update_limits`) and ``SIDE_QUEUE_BYTES`` of side-channel
records; a record the client must not miss (REPLY, NODE) drops a client that does not
read (`_push_control`); a full monitor counts an overrun (`_push_side`). On the virtual
clock a clocked participant gets its queue with its TICK, other clients in batches
(`_mark`, `_flush_lazy`); `_flush` writes what the socket takes and waits for
writability for the rest; while a lossless queue holds the clock, clients that are not
clocked are not read (`_pause_reads`). `_drop` ends a session. The clients to flush
(``_dirty``, ``_lazy``) are ordered sets (dicts): queues are handed out in the order the
clients were marked, so the side records that in-process tasks publish in one tick reach
the monitors (the recording's ``/events``) in the same order in every run.
"""
from __future__ import annotations

import selectors
import time

from . import protocol as P
from .frame import BusFrame
from .peer import Peer

LOSSLESS_FACTOR = 4                 # a lossless client's hard limit, in multiples of its queue limit,
LOSSLESS_HARD_MIN = 100_000         # ... and at least this (a burst of reads delivered at once)
SIDE_QUEUE_BYTES = 8 << 20          # side-channel bytes queued per client
LAZY_FLUSH_S = 0.02        # virtual clock: batch period for non-clocked clients (monitors, dump, ...)
LAZY_MAX_RECORDS = 2000    # ... or as soon as a queue holds this many records
_RECV_SIZE = 1 << 16        # larger recv() buffers cost an mmap per call


class SessionMixin:
    """Reading the clients and flushing their queues (see the module docstring)."""

    def _read(self, c: Peer) -> None:
        try:
            chunk = c.sock.recv(_RECV_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except ConnectionResetError:
            # the peer closed with records of ours unread (a Unix socket then resets, not EOF):
            # a disconnect like any other, judged by what it left pending
            chunk = b""
        except OSError as exc:
            self._drop(c, f"socket error: {exc}")
            return
        if not chunk:
            if c.reader.pending:
                self._drop(c, f"disconnected mid-record ({c.reader.pending} bytes pending)")
            else:
                self._drop(c, "disconnected", clean=True)
            return
        self._feed(c, chunk)

    def _feed(self, c: Peer, chunk: bytes) -> None:
        """Handle the bytes a client sent (from its socket, or from an in-process link)."""
        # the time the frames of this read are queued at: the open tick (virtual clock), or their
        # arrival (wall clock: the frames of one read arrived together and compete as such)
        self._arrival_ns = self.wall_ns() if self.clock == "wall" else self.now_ns
        try:
            records = c.reader.feed(chunk)
            for rtype, body in records:
                if c.cid not in self._clients:
                    return
                self._handle(c, rtype, body)
            if c.reader.error:
                raise P.ProtocolError(c.reader.error)
        except P.ProtocolError as exc:
            self._drop(c, f"protocol error: {exc}")
        except Exception as exc:  # any malformed content (wrong JSON types...) drops only this client
            self._drop(c, f"bad record: {type(exc).__name__}: {exc}")

    def _feed_items(self, c: Peer, items: list) -> None:
        """What an in-process link's structured lane sent, in order: records (bytes, as `_feed`
        takes them; a SIDE record made from a dict as `P.ObjectSide`), frames as tuples ``(id,
        flags, dlc, data)`` the client checked and DONE as its next wake (an int)."""
        self._arrival_ns = self.wall_ns() if self.clock == "wall" else self.now_ns
        reader = c.reader
        clients, cid = self._clients, c.cid
        try:
            for item in items:
                if cid not in clients:
                    return
                if item.__class__ is tuple:
                    # a frame of an in-process node's structured lane (fields the client checked
                    # with `P.check_frame`): the FRAME record's sender checks, then the medium
                    # (`_check_frame_sender` and `_enqueue_frame`, inline: every frame; a measured
                    # per-frame cut, kept on purpose). A copy of requests.RequestsMixin._enqueue_frame:
                    # change both together
                    if not c.hello or c.role == "control":
                        self._check_frame_sender(c)
                    can_id, flags, dlc, data = item
                    c.seq += 1
                    c.tx_frames += 1
                    self.medium.enqueue(BusFrame(can_id, flags & ~P.F_OWN, dlc, data, cid, c.node, c.seq),
                                        self._arrival_ns)
                    continue
                if item.__class__ is int:    # DONE(next wake), as `_handle` takes the record
                    self._on_done(c, P.check_time(item, "DONE wake", allow_none=True))
                    continue
                cls = item.__class__
                object_side = (cls is P.ObjectSide or cls is P.PayloadSide) and not reader.buf   # its one record
                for rtype, body in reader.feed(item):
                    if c.cid not in self._clients:
                        return
                    self._handle(c, rtype, body, object_side and rtype == P.SIDE,
                                 item.payload if object_side and cls is P.PayloadSide else None)
                if reader.error:
                    raise P.ProtocolError(reader.error)
        except P.ProtocolError as exc:
            self._drop(c, f"protocol error: {exc}")
        except Exception as exc:  # as _feed: only this client is dropped
            self._drop(c, f"bad record: {type(exc).__name__}: {exc}")

    def _reply(self, c: Peer, obj) -> None:
        self._push_control(c, P.pack_json(P.REPLY, obj))

    def _push_control(self, c: Peer, rec: bytes) -> None:
        """Queue a record the client must not miss (REPLY, NODE...): a client whose queue is past
        its hard limit (records, or bytes of records other than frames) does not read and is dropped."""
        budget = LOSSLESS_FACTOR * SIDE_QUEUE_BYTES
        if len(c.chunks) >= c.hard or c.side_bytes + len(rec) > budget:
            self._flush(c)
            if c.cid in self._clients and (len(c.chunks) >= c.hard or c.side_bytes + len(rec) > budget):
                self._drop(c, f"not reading: {len(c.chunks)} records, {c.side_bytes} bytes queued")
                return
        if c.cid not in self._clients:
            return
        c.chunks.append(rec)
        c.side_bytes += len(rec)
        self._dirty[c] = None

    def _push_side(self, m: Peer, rec: bytes) -> None:
        """Queue a side-channel record for a monitor within its limits (else an overrun)."""
        n = len(m.chunks)
        if m.side_bytes + len(rec) > (LOSSLESS_FACTOR * SIDE_QUEUE_BYTES if m.lossless else SIDE_QUEUE_BYTES) \
                or n >= (m.hard if m.lossless else m.limit):
            self._flush(m)
            if m.cid not in self._clients:
                return
            if m.side_bytes + len(rec) > (LOSSLESS_FACTOR * SIDE_QUEUE_BYTES if m.lossless
                                          else SIDE_QUEUE_BYTES) or len(m.chunks) >= (m.hard if m.lossless
                                                                                      else m.limit):
                m.overruns += 1
                return
        m.chunks.append(rec)
        m.side_bytes += len(rec)
        self._mark(m)

    def _update_limits(self) -> None:
        """Per-client queue limits: ``max_queue``, shared so that all clients stay within
        ``max_total_queue``."""
        n = max(1, sum(1 for c in self._clients.values() if c.hello))
        limit = max(1, min(self.max_queue, self.max_total_queue // n))
        for c in self._clients.values():
            c.limit = limit
            c.hard = max(LOSSLESS_FACTOR * limit, LOSSLESS_HARD_MIN) if c.lossless else LOSSLESS_FACTOR * limit

    def _pausable(self, c: Peer) -> bool:
        return not c.lossless and not c.clocked

    def _pause_reads(self, paused: bool) -> None:
        """Backpressure of a full lossless queue (virtual clock): stop reading the clients that are
        not clocked (their frames would queue without bound); clocked participants wait for a tick
        anyway. Their sockets fill and their sends block, as on a busy bus."""
        if paused == self._reads_paused:
            return
        self._reads_paused = paused
        sel = self._sel
        for c in self._clients.values():
            if not self._pausable(c) or c.fd < 0:     # fd -1: an in-process link, not in the selector
                continue
            try:
                if paused:
                    sel.unregister(c.sock)
                else:
                    sel.register(c.sock, selectors.EVENT_READ | (selectors.EVENT_WRITE if c.wreg else 0), c)
            except (KeyError, ValueError, OSError):
                pass

    def _mark(self, c: Peer) -> None:
        """Schedule a client's queue for sending.

        Virtual clock: a clocked participant gets its frames with its next TICK
        (nothing it could do with them earlier), other clients in batches every
        LAZY_FLUSH_S of wall time; this keeps the number of socket writes, and so
        of process wake-ups, per event rather than per frame. Order and content
        of what each client receives are unchanged. Wall clock: at once."""
        if self.clock != "virtual" or len(c.chunks) >= LAZY_MAX_RECORDS:
            self._dirty[c] = None
        elif not c.clocked:
            self._lazy[c] = None

    def _flush_lazy(self, force: bool = False) -> None:
        now = time.monotonic()
        if self._lazy and (force or now - self._lazy_t >= LAZY_FLUSH_S):
            self._dirty.update(self._lazy)
            self._lazy = {}
            self._lazy_t = now

    def _flush_all(self) -> None:
        if not self._dirty:
            return
        dirty, self._dirty = self._dirty, {}
        for c in dirty:
            if c.cid in self._clients and not c.blocked:
                self._flush(c)

    def _flush(self, c: Peer, final: bool = False) -> None:
        try:
            done = c.write()
        except OSError as exc:
            if final:
                return
            if isinstance(exc, (BrokenPipeError, ConnectionResetError)):
                pending = c.reader.pending
                self._drop(c, "disconnected" + (f" mid-record ({pending} bytes pending)" if pending else ""),
                           clean=not pending)
            else:
                self._drop(c, f"send failed: {exc.strerror or exc}")
            return
        if final:
            return
        if not done and not c.wreg:
            c.wreg = True
            if not (self._reads_paused and self._pausable(c)):
                self._sel.modify(c.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, c)
        elif done and c.wreg:
            c.wreg = False
            if not (self._reads_paused and self._pausable(c)):
                try:
                    self._sel.modify(c.sock, selectors.EVENT_READ, c)
                except (KeyError, ValueError):
                    pass

    def _drop(self, c: Peer, reason: str, clean: bool = False) -> None:
        if self._clients.pop(c.cid, None) is None:
            return
        if c.hello or not clean:
            (self.log.info if clean else self.log.warning)("client %s dropped: %s", c.node, reason)
        try:
            self._sel.unregister(c.sock)
        except (KeyError, ValueError):
            pass
        c.sock.close()
        self.vclock.leave(c.cid)
        if self._names.get(c.node) is c:
            del self._names[c.node]
        self._nodes.pop(c.cid, None)
        if c in self._lossless:
            self._lossless.remove(c)
        if c.hello:
            self._update_limits()
        if c in self._monitors:
            self._monitors.remove(c)
        if c in self._can_clients:
            self._can_clients.remove(c)
            self._routes.clear()
        self._dirty.pop(c, None)
        self._lazy.pop(c, None)
        self._dropped.append({"node": c.node, "reason": reason, "overruns": c.overruns})
        del self._dropped[:-100]
        if c.hello or not clean:         # a bare connect-and-close is a probe, not a client
            self.event("client_dropped", node=c.node, client=c.cid, reason=reason)
