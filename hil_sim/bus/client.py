"""python-can interface ``hilsim``: a client of the bench's virtual CAN bus server.

Every frame a client sends on a channel reaches every other client of that
channel once the server's medium model has carried it (and the sender too,
with ``receive_own_messages=True``), stamped with its delivery time.
Side-channel records (plant truth, events) reach only clients opened with
``monitor=True``; plain CAN clients see frames only.

``Message.timestamp`` (``timestamps=``): on a wall-clock server epoch seconds
(``time.time()``'s clock, as every python-can interface gives), on a virtual-clock
server virtual seconds since the bus started (there is no wall time to give: a
virtual second may take a millisecond). Monitor clients (the bench's recorder) get
bus time on both clocks, the time base of the side channel (``timestamps="bus"``).

When the server ends (``on_server_end=``): ``"raise"`` (bench processes and
``hil-sim`` tools, which name themselves with ``node=``, and every clocked or
monitor client): ``recv`` raises ``can.CanOperationError`` "... shut down".
``"wait"`` (the default for an anonymous plain client: python-can's own tools,
``can.logger``, ``can.viewer``, ``cantools monitor``): one WARNING is logged,
``recv`` returns None (after its timeout) while no server is on the channel and
the client connects to the next server on the channel by itself (one INFO), as a
SocketCAN client keeps reading ``vcan0`` across restarts of the sender; ``send``
raises meanwhile. Ctrl-C ends such a tool cleanly (its log file complete).
"""
from __future__ import annotations

import inspect
import logging
import os
import select
import socket
import struct
import sys
import threading
import time
from collections import deque
from operator import index as _index

import can
from can.bus import CanProtocol

from . import protocol as P
from .paths import channel_of, socket_dir, socket_path as _socket_path
from .security import SocketSecurityError, check_dir, check_socket_file, read_token

log = logging.getLogger("can.hilsim")
_CAN_LOG = logging.getLogger("can.bus")       # where can.BusABC.recv logs what it received

TX_BUFFER_MAX = 1 << 16     # a tick's buffered output is written early past this size
TX_BUFFER_ITEMS = 2048      # ... on an in-process link's structured lane: past this many records
_RECV_SIZE = 1 << 16        # larger recv() buffers cost an mmap per call
MAX_FILTER_CACHE = 4096     # remembered filter results (ID, extended); cleared when full


class HilSimMessage(can.Message):
    """A received frame; ``sender`` is the node name the server recorded for it."""

    __slots__ = ("sender",)


# can.Message's leading parameters, in the order _parse passes them positionally
_MESSAGE_ARGS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
                 "dlc", "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")
if tuple(inspect.signature(can.Message).parameters)[:len(_MESSAGE_ARGS)] != _MESSAGE_ARGS:
    raise ImportError(f"hilsim: can.Message({', '.join(inspect.signature(can.Message).parameters)}) "
                      "does not take the positional parameters this client passes")

# FRAME flags byte -> (is_extended_id, is_remote_frame, is_error_frame, is_fd, bitrate_switch,
# error_state_indicator, is_rx) of the received message
_FLAG_FIELDS = tuple((bool(f & P.F_EXT), bool(f & P.F_RTR), bool(f & P.F_ERR), bool(f & P.F_FD),
                      bool(f & P.F_BRS), bool(f & P.F_ESI), not f & P.F_OWN) for f in range(256))


def no_server_message(channel: str, path) -> str:
    return (f"no hilsim bus server on channel '{channel}' (socket {path}): "
            f"start one with 'hil-sim bus -c {channel}'")


def player_on_virtual_clock(channel: str) -> str:
    """The one line python-can's player gets on a virtual-clock bus (it is not a clocked
    participant: its frames would go out as fast as the bus carries them)."""
    return (f"hilsim: channel '{channel}' runs the virtual clock and can.player does not drive it, so the "
            f"recorded timing is lost; use 'hil-sim replay FILE -c {channel}' (keeps it in virtual time) "
            f"or a wall-clock bus ('hil-sim bus -c {channel} --clock wall')")


def _main_is_can_player() -> bool:
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    return (getattr(spec, "name", "") == "can.player"
            or os.path.basename(sys.argv[0] if sys.argv else "") in ("can_player", "can.player"))


class NoServerError(Exception):
    """Nobody listens on the socket (yet)."""


def connect_socket(path, timeout_s: float) -> socket.socket:
    """Connect to a server's socket, retrying until ``timeout_s`` while there is none; the
    folder and the socket file are checked first (:mod:`hil_sim.bus.security`).

    Raises SocketSecurityError (unsafe: never used), NoServerError, or OSError."""
    deadline = time.monotonic() + max(0.0, timeout_s)
    while True:
        try:
            check_dir(path.parent)
            present = check_socket_file(path)
        except FileNotFoundError:
            present = False
        if present:
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                s.connect(str(path))
                return s
            except (FileNotFoundError, ConnectionRefusedError, NotADirectoryError):
                s.close()
            except OSError:
                s.close()
                raise
        if time.monotonic() >= deadline:
            raise NoServerError()
        time.sleep(0.05)


def hello_refusal(records) -> str | None:
    """The error of a REPLY refusing a HELLO among ``records`` (the server then closes)."""
    for rtype, body in records:
        if rtype == P.REPLY:
            reply = P.unpack_json(body)
            if isinstance(reply, dict) and reply.get("ok") is False:
                return str(reply.get("error"))
    return None


class HilSimBus(can.BusABC):
    """A python-can bus on a hilsim server; see the module docstring."""

    def __init__(self, channel: str = "eawd0", node: str = "", clocked: bool = False, monitor: bool = False,
                 lossless: bool = False, socket_path=None, receive_own_messages: bool = False,
                 can_filters=None, connect_timeout_s: float = 2.0, handshake_timeout_s: float = 5.0,
                 on_server_end: str | None = None, timestamps: str | None = None,
                 **kwargs) -> None:
        # kwargs from python-can tools (bitrate, fd, data_bitrate, ...) are accepted and ignored:
        # the server owns the bitrate.
        channel = str(channel or "eawd0")
        self.channel = channel
        try:
            self._path = _socket_path(channel, socket_path)
        except ValueError as exc:
            raise can.CanInitializationError(str(exc)) from None
        self.channel_info = f"hilsim channel '{channel}' ({self._path})"
        self.node = node or ""          # empty: the server names it (client-<pid>)
        self._clocked = bool(clocked)
        self._monitor = bool(monitor)
        anonymous_plain = not node and not self._clocked and not self._monitor
        self._server_end = on_server_end or ("wait" if anonymous_plain else "raise")
        if self._server_end not in ("wait", "raise") or (self._server_end == "wait" and self._clocked):
            raise can.CanInitializationError(f"hilsim: on_server_end={on_server_end!r}: expected 'raise' "
                                             "or 'wait' ('wait' not for clocked participants)")
        self._timestamps = timestamps or ("bus" if self._monitor else "auto")
        if self._timestamps not in ("auto", "bus", "epoch"):
            raise can.CanInitializationError(f"hilsim: timestamps={timestamps!r}: expected 'auto', "
                                             "'bus' or 'epoch'")
        self._lost = False                  # on_server_end="wait": the server ended, none back yet
        self._next_try = 0.0
        self._ts_offset = 0.0               # added to the server's stamps (epoch on the wall clock)
        self._receive_own = bool(receive_own_messages)
        self._send_lock = threading.Lock()
        self._txbuf: list[bytes] = []        # virtual clock: what this tick sends, written with DONE
        self._txbuf_len = 0
        self._in_tick = False
        self._read_lock = threading.Lock()
        self._reader = P.RecordReader()
        self._rx: deque[HilSimMessage] = deque()
        self._side: deque = deque()
        self._ticks: deque[int] = deque()
        self._replies: deque = deque()
        self._nodes: dict[int, str] = {}
        self._frame_sink = None             # set_frame_sink: the lane's frames go there, not to recv
        self._frame_sink_many = False       # ... as one list per read
        self._match_cache: dict = {}        # (id, extended) -> passes the filters (_filter_match)
        self._match_for = None              # the filter list the cache is for
        self._closed = False
        self._last_tick_ns = 0
        self._filters_ready = False
        if kwargs.get("fd"):
            self._can_protocol = CanProtocol.CAN_FD
        self._lossless = bool(lossless) and self._monitor
        self._handshake_timeout_s = float(handshake_timeout_s)
        self._sock = self._connect(float(connect_timeout_s))
        # an in-process link's structured lane: frames go as checked tuples, not packed records
        self._lane = bool(getattr(self._sock, "lane", False))
        self._open_session(can_filters)
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        self._filters_ready = True
        if not self._clocked and not self._monitor and self.clock_mode == "virtual" and _main_is_can_player():
            print(player_on_virtual_clock(channel), file=sys.stderr)

    def _open_session(self, can_filters) -> None:
        """HELLO/WELCOME on the connected socket; sets the clock and timestamp references."""
        role = ("recorder" if self._lossless and not self._clocked else "participant" if self._clocked
                else "monitor" if self._monitor else "participant")
        hello = {"node": self.node, "clocked": self._clocked, "monitor": self._monitor,
                 "lossless": self._lossless, "receive_own": self._receive_own, "role": role,
                 "filters": _filters_json(can_filters), "pid": os.getpid()}
        token = read_token(self._path)
        if token is not None:
            hello["token"] = token
        self._ts_offset = 0.0
        self._welcome = self._handshake(hello, self._handshake_timeout_s)
        self.node = str(self._welcome.get("node") or self.node)
        self._mono0_ns = int(self._welcome["mono0_ns"])
        # wall clock: bus time + the server's start in epoch seconds = epoch time of delivery
        # (CLOCK_MONOTONIC is one clock for every process on the machine)
        epoch = self._timestamps == "epoch" or (self._timestamps == "auto" and self.clock_mode == "wall")
        self._ts_offset = (time.time() - (time.monotonic_ns() - self._mono0_ns) / 1e9) if epoch else 0.0

    # ------------------------------------------------------------ connection
    def _connect(self, timeout_s: float) -> socket.socket:
        # a node of an in-process bench gets an in-process link (no socket, the same records); only
        # a process that runs one has hil_sim.bus.local loaded, the others need not import it
        local = sys.modules.get("hil_sim.bus.local")
        try:
            link = local.connect_local(self._path) if local is not None else None
            if link is not None:
                return link
            return connect_socket(self._path, timeout_s)
        except SocketSecurityError as exc:
            raise can.CanInitializationError(str(exc)) from None
        except NoServerError:
            raise can.CanInitializationError(no_server_message(self.channel, self._path)) from None
        except OSError as exc:
            raise can.CanInitializationError(
                f"cannot connect to hilsim socket {self._path}: {exc.strerror or exc}") from None

    def _handshake(self, hello: dict, timeout_s: float) -> dict:
        try:
            self._sock.sendall(P.pack_json(P.HELLO, hello))
            deadline = time.monotonic() + timeout_s
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise can.CanInitializationError(
                        f"hilsim bus server on {self._path} did not answer within {timeout_s:g} s")
                welcome = self._pump(left, want_welcome=True)
                if isinstance(welcome, dict):
                    return welcome
                refusal = next((r.get("error") for r in self._replies
                                if isinstance(r, dict) and r.get("ok") is False), None)
                if refusal is not None:
                    self._sock.close()
                    raise can.CanInitializationError(f"hilsim bus server on {self._path} refused the "
                                                     f"connection: {refusal}")
        except (OSError, can.CanOperationError) as exc:
            self._sock.close()
            raise can.CanInitializationError(f"hilsim handshake with {self._path} failed: {exc}") from None

    @property
    def clock_mode(self) -> str:
        """``"virtual"`` or ``"wall"``: the clock the server runs."""
        return self._welcome["clock"]

    @property
    def server_bitrate(self) -> int:
        """The server's modelled bitrate in bit/s (0 = unlimited)."""
        return int(self._welcome["bitrate"])

    # ------------------------------------------------------------ reading
    def _pump(self, timeout: float | None, want_welcome: bool = False, queue: deque | None = None):
        """Read what the server sent, waiting up to ``timeout`` s (None: forever) for data.

        Returns True when records were read (the WELCOME dict when ``want_welcome``)."""
        if not self._read_lock.acquire(timeout=-1 if timeout is None else max(0.0, timeout)):
            return False
        try:
            if queue:                # another thread read what we wait for while we waited for the lock
                return True
            try:
                if timeout is None:
                    chunk = self._sock.recv(_RECV_SIZE)
                elif timeout > 0:
                    if not self._readable(timeout):
                        return False
                    chunk = self._sock.recv(_RECV_SIZE)
                else:
                    if self._lane_empty():       # what its non-blocking recv would raise
                        return False
                    chunk = self._sock.recv(_RECV_SIZE, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return False
            except OSError as exc:
                if self._is_shutdown:
                    return False
                raise can.CanOperationError(f"hilsim bus connection lost: {exc.strerror or exc}") from None
            if not chunk:
                if self._is_shutdown:
                    return False
                self._closed = True
                raise can.CanOperationError(f"hilsim bus server on channel '{self.channel}' closed the "
                                            "connection")
            return self._parse(chunk, want_welcome)
        finally:
            self._read_lock.release()

    def _lane_empty(self) -> bool:
        """An in-process link (the structured lane) with nothing to read, still open at both
        ends: a non-blocking read would find nothing (`_pump`, `recv`, every drain)."""
        if not self._lane:
            return False
        link = self._sock
        return not (link.inbox or link.eof or link.gone)

    def _readable(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s until the connection has data (an in-process link waits its own way)."""
        poll = getattr(self._sock, "poll", None)
        if poll is not None:
            return poll(timeout)
        r, _, _ = select.select([self._sock], [], [], timeout)
        return bool(r)

    def _parse(self, chunk, want_welcome: bool):
        if chunk.__class__ is list:
            return self._parse_lane(chunk, want_welcome)
        try:
            records = self._reader.feed(chunk)
        except P.ProtocolError as exc:
            raise can.CanOperationError(f"hilsim bus: bad data from the server: {exc}") from None
        welcome = None
        rx_append = self._rx.append
        unpack = P.FRAME_BODY.unpack_from
        nodes = self._nodes
        channel = self.channel
        flag_fields = _FLAG_FIELDS
        ts_offset = self._ts_offset
        for rtype, body in records:
            if rtype == P.FRAME:
                ts, can_id, flags, dlc, snd = unpack(body)
                ts += ts_offset
                ext, rtr, err, fd, brs, esi, is_rx = flag_fields[flags]
                # positional: much cheaper than keywords (order checked at import, _MESSAGE_ARGS)
                m = HilSimMessage(ts, can_id, ext, rtr, err, channel, dlc, bytearray(body[16:]), fd, is_rx,
                                  brs, esi)
                m.sender = nodes.get(snd, "")
                rx_append(m)
            elif rtype == P.TICK:
                self._ticks.append(P.unpack_i64(body))
            elif rtype == P.SIDE:
                self._side.append(P.unpack_side(body))
            elif rtype == P.NODE:
                nodes[P.U16.unpack_from(body)[0]] = bytes(body[2:]).decode(errors="replace")
            elif rtype == P.REPLY:
                self._replies.append(P.unpack_json(body))
            elif rtype == P.WELCOME:
                welcome = P.unpack_json(body)
            elif rtype == P.BYE:
                self._closed = True
        if want_welcome:
            return welcome
        return True

    def _parse_lane(self, items: list, want_welcome: bool):
        """What an in-process link's structured lane delivered, in order: frame tuples
        ``(timestamp_s, id, flags, dlc, sender, data)`` become messages as `_parse` makes them
        from FRAME records, a TICK is its time (an int); the other records (bytes) go through
        `_parse`."""
        welcome = None
        rx_append = self._rx.append
        nodes = self._nodes
        channel = self.channel
        flag_fields = _FLAG_FIELDS
        ts_offset = self._ts_offset
        sink = self._frame_sink
        batch = [] if self._frame_sink_many else None
        for item in items:
            if item.__class__ is tuple:
                ts, can_id, flags, dlc, snd, data = item
                ext, rtr, err, fd, brs, esi, is_rx = flag_fields[flags]
                if sink is not None:
                    if batch is not None:
                        batch.append((ts + ts_offset, can_id, ext, rtr, err, fd, dlc, data, nodes.get(snd, "")))
                    else:
                        sink(ts + ts_offset, can_id, ext, rtr, err, fd, dlc, data, nodes.get(snd, ""))
                    continue
                m = HilSimMessage(ts + ts_offset, can_id, ext, rtr, err, channel, dlc, bytearray(data), fd,
                                  is_rx, brs, esi)
                m.sender = nodes.get(snd, "")
                rx_append(m)
            elif item.__class__ is int:          # TICK: the tick's time
                self._ticks.append(item)
            elif item.__class__ is P.PayloadSide and not self._reader.buf:
                # one SIDE record with the dict its JSON reads back as (`P.PayloadSide`): a copy
                self._side.append((*P.unpack_side(memoryview(item)[P.HEADER.size:]), dict(item.payload)))
            else:
                got = self._parse(item, want_welcome)
                if want_welcome and got is not None:
                    welcome = got
                ts_offset = self._ts_offset
        if batch:
            sink(batch)
        if want_welcome:
            return welcome
        return True

    def set_frame_sink(self, sink, many: bool = False) -> bool:
        """In-process monitors (the bench's recorder): hand every frame the structured lane
        delivers to ``sink(timestamp_s, id, is_extended_id, is_remote_frame, is_error_frame,
        is_fd, dlc, data, sender)`` as it is read, in delivery order, instead of queueing a
        message for `recv` (no message objects); ``many``: ``sink(frames)`` once per read with
        the list of those tuples, in the same order. False (nothing set) on a socket or with
        filters: frames then come from `recv` as usual."""
        if not self._lane or self._filters is not None:
            return False
        self._frame_sink = sink
        self._frame_sink_many = bool(many)
        return True

    def _wait_for(self, queue: deque, timeout: float | None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not queue:
            if self._is_shutdown:
                return False
            if self._closed:
                raise can.CanOperationError(f"hilsim bus server on channel '{self.channel}' shut down")
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                self._pump(0.0, queue=queue)
                return bool(queue)
            self._pump(left, queue=queue)
        return True

    def recv(self, timeout: float | None = None):
        """`can.BusABC.recv`, with a fast path for a frame that is already queued: the
        same filter test and receive log, without the base class's timer and loop (a
        bench node calls this tens of thousands of times a run). Anything else (an empty
        queue: wait, time out) is the base class's own."""
        got = self.recv_ready(1)
        if got:
            return got[0]
        if timeout is not None and timeout <= 0 and self._lane_empty() \
                and not (self._closed or self._lost or self._is_shutdown):
            # nothing queued and nothing on the in-process link: what the base class's one
            # non-blocking read would find (the drain at the end of every wake-up)
            return None
        return super().recv(timeout)

    def recv_ready(self, limit: int) -> list:
        """The frames (at most ``limit``) that `recv(timeout=0)` would return now one by one from
        what is already read, in order, with the same filter test and receive log, in one call
        and without reading the connection (an empty list: nothing read is left; `recv` then
        reads). A bench node's drain at each wake-up takes its frames so (`hil_sim.core.drain`).
        One reader at a time, as for `recv` (python-can's buses): another thread may read the
        connection meanwhile (its frames are appended, left for the next call), not take frames."""
        rx = self._rx
        if not rx:
            return []
        log = _CAN_LOG.isEnabledFor(self.RECV_LOGGING_LEVEL)
        n = len(rx)
        if n <= limit and not log:
            # all of it (a drain's usual case), in two passes without a test per frame of the count
            # taken: the n frames there now (what another thread appends meanwhile stays queued)
            popleft = rx.popleft
            msgs = [popleft() for _ in range(n)]
            if self._filters is None:
                return msgs
            match = self._filter_match
            return [msg for msg in msgs if match(msg)]
        match = None if self._filters is None else self._filter_match
        out = []
        append, popleft = out.append, rx.popleft
        while rx and len(out) < limit:
            msg = popleft()
            if match is not None and not match(msg):
                continue
            if log:
                _CAN_LOG.log(self.RECV_LOGGING_LEVEL, "Received: %s", msg)
            append(msg)
        return out

    def _filter_match(self, msg) -> bool:
        """`_matches_filters`, remembered per (ID, extended), on which alone it depends (an ECU
        has a filter per supervised message and tests every frame against them in turn);
        forgotten when the filters change (`set_filters`, a new ``_filters`` list)."""
        cache = self._match_cache
        if self._match_for is not self._filters:
            cache.clear()
            self._match_for = self._filters
        key = (msg.arbitration_id, msg.is_extended_id)
        hit = cache.get(key)
        if hit is None:
            if len(cache) >= MAX_FILTER_CACHE:
                cache.clear()
            hit = cache[key] = self._matches_filters(msg)
        return hit

    def _recv_internal(self, timeout: float | None):
        rx = self._rx
        if rx:
            return rx.popleft(), False
        deadline = None if timeout is None else time.monotonic() + timeout
        if not self._lost:
            try:
                if self._wait_for(rx, timeout):
                    return rx.popleft(), False
                return None, False
            except can.CanOperationError as exc:
                if self._server_end != "wait" or self._is_shutdown:
                    raise
                self._server_gone(exc)
        return self._await_server(deadline), False

    # ------------------------------------------------------------ on_server_end="wait"
    def _server_gone(self, exc: Exception) -> None:
        self._lost = True
        self._next_try = 0.0
        try:
            self._sock.close()
        except OSError:
            pass
        log.warning("hilsim: the bus server on channel '%s' ended (%s); recv() returns None until a "
                    "server is back on the channel (Ctrl-C ends)", self.channel, exc)

    def _reconnect(self) -> bool:
        try:
            sock = connect_socket(self._path, 0.0)
        except (NoServerError, SocketSecurityError, OSError):
            return False
        self._sock = sock
        self._lane = False
        self._reader = P.RecordReader()
        for q in (self._rx, self._side, self._ticks, self._replies):
            q.clear()
        self._nodes.clear()
        self._closed = False
        try:
            self._open_session(self.filters)
        except can.CanInitializationError:
            return False
        self._lost = False
        log.info("hilsim: a bus server is back on channel '%s'", self.channel)
        return True

    def _await_server(self, deadline: float | None):
        """While the server is away: try to connect every 0.2 s until ``deadline``; then
        receive as usual. None when nothing arrived."""
        while not self._is_shutdown:
            now = time.monotonic()
            if self._lost and now >= self._next_try:
                self._next_try = now + 0.2
                self._reconnect()
            if not self._lost:
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                try:
                    if self._wait_for(self._rx, left):
                        return self._rx.popleft()
                except can.CanOperationError as exc:
                    self._server_gone(exc)
                    continue
                return None
            if deadline is not None and now >= deadline:
                return None
            time.sleep(min(0.05, self._next_try - now) if deadline is None
                       else max(0.0, min(0.05, deadline - now, self._next_try - now)))
        return None

    # ------------------------------------------------------------ writing
    def _send_raw(self, data: bytes, now: bool = False) -> None:
        if self._lane:
            self._send_items([data], now)
            return
        # Virtual clock, inside a tick: everything this participant sends is queued at the
        # tick's time whether it reaches the server now or with DONE, so it is buffered and
        # goes out in one write with DONE (one wake-up of the server per tick, not per frame).
        if now and self._txbuf:
            data = self._take_txbuf() + data      # requests that wait for a reply: keep order
        elif getattr(self, "_in_tick", False) and not now:
            with self._send_lock:
                self._txbuf.append(data)
                self._txbuf_len += len(data)
                if self._txbuf_len < TX_BUFFER_MAX:
                    return
                data = b"".join(self._txbuf)
                self._txbuf, self._txbuf_len = [], 0
        try:
            with self._send_lock:
                self._sock.sendall(data)
        except OSError as exc:
            raise can.CanOperationError(f"hilsim bus send failed: {exc.strerror or exc}") from None

    def _take_txbuf(self):
        """What this tick buffered: bytes, or on the lane the list of records and frame tuples."""
        with self._send_lock:
            buf = self._txbuf
            self._txbuf, self._txbuf_len = [], 0
        return buf if self._lane else b"".join(buf)

    def _send_items(self, items: list, now: bool = False) -> None:
        """`_send_raw` on an in-process link's structured lane: records (bytes), frame tuples
        ``(id, flags, dlc, data)`` and DONE (its next wake, an int), buffered within a tick the
        same way, handed over in order: the lane's one way out."""
        if now and self._txbuf:
            items = self._take_txbuf() + items
        elif self._in_tick and not now:
            with self._send_lock:
                buf = self._txbuf
                buf.extend(items)
                if len(buf) < TX_BUFFER_ITEMS:
                    return
                self._txbuf = []
            items = buf
        try:
            with self._send_lock:
                self._sock.send_items(items)
        except OSError as exc:
            raise can.CanOperationError(f"hilsim bus send failed: {exc.strerror or exc}") from None

    @staticmethod
    def _frame_fields(msg: can.Message) -> tuple:
        """``(id, flags, dlc, data)`` of a message to send, checked (`_checked_fields`)."""
        flags = ((P.F_EXT if msg.is_extended_id else 0) | (P.F_RTR if msg.is_remote_frame else 0)
                 | (P.F_ERR if msg.is_error_frame else 0) | (P.F_FD if msg.is_fd else 0)
                 | (P.F_BRS if msg.bitrate_switch else 0) | (P.F_ESI if msg.error_state_indicator else 0))
        return HilSimBus._checked_fields(msg.arbitration_id, flags, msg.dlc, bytes(msg.data) if msg.data else b"")

    @staticmethod
    def _checked_fields(can_id, flags: int, dlc, data: bytes) -> tuple:
        """``(id, flags, dlc, data)`` checked for sending (`P.check_frame`, refused with
        `_cannot_send`'s ValueError; a negative or non-integer id or dlc fails as struct packing
        of the FRAME record does): the one check of `send`, `send_fields` and `send_many`."""
        if can_id.__class__ is not int or dlc.__class__ is not int or can_id < 0 or dlc < 0:
            try:
                can_id, dlc = _index(can_id), _index(dlc)
            except TypeError:
                raise struct.error("required argument is not an integer") from None
            if can_id < 0 or dlc < 0:
                raise struct.error(f"hilsim bus: cannot send id {can_id} dlc {dlc}: out of range")
        try:
            P.check_frame(can_id, flags, dlc, len(data))
        except P.ProtocolError as exc:
            raise _cannot_send(can_id, exc) from None
        return can_id, flags, dlc, data

    @staticmethod
    def _frame_record(timestamp_s: float, fields: tuple) -> bytes:
        """The FRAME record of checked ``(id, flags, dlc, data)`` (the socket's wire format)."""
        can_id, flags, dlc, data = fields
        return P.FRAME_HEAD.pack(P.FRAME_BODY.size + len(data), P.FRAME, timestamp_s, can_id, flags, dlc, 0) + data

    def _send_frame(self, fields: tuple, timestamp_s: float = 0.0) -> None:
        """Send checked ``(id, flags, dlc, data)``: the lane's tuple or the socket's FRAME record
        (`send`, `send_fields`; buffered within a tick)."""
        if self._lane:
            self._send_items([fields])
        else:
            self._send_raw(self._frame_record(timestamp_s, fields))

    def _no_server(self) -> can.CanOperationError:
        """What sending raises while no server is on the channel (``on_server_end="wait"``)."""
        return can.CanOperationError(f"hilsim bus server on channel '{self.channel}' shut down "
                                     "(no server on the channel now)")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._lost:
            raise self._no_server()
        self._send_frame(self._frame_fields(msg), msg.timestamp or 0.0)

    def send_fields(self, can_id: int, is_extended_id: bool, data) -> None:
        """`send` of ``can.Message(arbitration_id=can_id, is_extended_id=is_extended_id,
        data=data)`` (a classic data frame, dlc ``len(data)``) without building the message
        (the TX layer sends its frames so)."""
        if self._lost:
            raise self._no_server()
        data = bytes(data)
        n = len(data)
        flags = P.F_EXT if is_extended_id else 0
        if can_id.__class__ is int and 0 <= can_id <= (0x1FFFFFFF if flags else 0x7FF) and n <= 8:
            fields = (can_id, flags, n, data)   # what `_checked_fields` returns for it (a classic frame)
        else:
            fields = self._checked_fields(can_id, flags, n, data)
        if self._lane and self._in_tick:
            # `_send_frame` -> `_send_items` inside a tick, inline (every frame a node sends): buffered
            # until the tick's DONE; a buffer that would reach its bound takes the general path
            with self._send_lock:
                buf = self._txbuf
                if len(buf) < TX_BUFFER_ITEMS - 1:
                    buf.append(fields)
                    return
        self._send_frame(fields)

    def send_many(self, msgs) -> None:
        """Send several frames in one socket write (they are queued together, in this order)."""
        if self._lane:
            self._send_items([self._frame_fields(m) for m in msgs])
        else:
            record = self._frame_record
            self._send_raw(b"".join([record(m.timestamp or 0.0, self._frame_fields(m)) for m in msgs]))

    def _apply_filters(self, filters) -> None:
        self._match_cache.clear()
        # The server pre-filters (python-can filters again); wait for its acknowledgement so
        # that every frame sent after set_filters() returns is filtered the new way.
        if self._filters_ready:
            self._send_raw(P.pack_json(P.FILTERS, _filters_json(filters)), now=True)
            if not self._wait_for(self._replies, 5.0):
                raise can.CanOperationError("hilsim bus server did not acknowledge new filters in 5 s")
            self._replies.popleft()

    # ------------------------------------------------------------ clock
    def clock_wait(self, next_wake_s: float | None) -> float:
        """Done with this tick; block until the tick at or after ``next_wake_s`` opens; returns its time.

        Virtual clock (``clocked=True`` only): every frame delivered at or before
        the returned time is readable with ``recv(timeout=0)``. ``None``: no wake of
        its own; the participant runs in the next tick any other participant opens.
        Wall clock: sleeps until ``next_wake_s`` seconds after the server started."""
        if self._welcome["clock"] == "wall":        # `clock_mode`, inline (every tick)
            if next_wake_s is not None:
                left = next_wake_s - (time.monotonic_ns() - self._mono0_ns) / 1e9
                if left > 0:
                    time.sleep(left)
            return (time.monotonic_ns() - self._mono0_ns) / 1e9
        if not self._clocked:
            raise RuntimeError("hilsim clock_wait: this bus was opened without clocked=True")
        if next_wake_s is not None and not 0 <= next_wake_s * 1e9 <= P.MAX_TIME_NS and next_wake_s >= 0:
            raise ValueError(f"hilsim clock_wait({next_wake_s!r}): at most {P.MAX_TIME_NS / 1e9:g} s")
        if next_wake_s is None:
            wake = P.NO_WAKE
        else:
            wake = int(round(next_wake_s * 1e9))
            if wake < 0:                     # max(0, ...), spelt out (every tick)
                wake = 0
        self._in_tick = False
        if self._lane:                       # the lane's DONE: the next wake, an int, after the tick's output
            self._send_items([wake], now=True)
        else:
            self._send_raw(P.pack_i64(P.DONE, wake), now=True)
        self._wait_for(self._ticks, None)
        self._last_tick_ns = self._ticks.popleft()
        self._in_tick = True
        return self._last_tick_ns / 1e9

    def now_s(self) -> float:
        """Bus time now: seconds since the server started (wall clock), or the time of the
        last tick this participant got (virtual clock; 0.0 before the first)."""
        if self.clock_mode == "wall":
            return (time.monotonic_ns() - self._mono0_ns) / 1e9
        return self._last_tick_ns / 1e9

    # ------------------------------------------------------------ side channel, stats
    def publish_side(self, topic: str, payload: dict, t_s: float | None = None) -> None:
        """Send a side-channel record (monitors receive it; the server stamps it unless ``t_s``)."""
        t_ns = -1 if t_s is None else int(round(t_s * 1e9))
        if self._lane and isinstance(payload, dict):
            # its JSON is an object: the server need not parse it; where reading it gives the dict
            # again exactly, in-process monitors get a copy of the dict and need not parse it either
            rec, back = P.pack_side_reads_back(topic, t_ns, payload)
            rec = P.payload_side(rec, dict(payload)) if back else P.ObjectSide(rec)
        else:
            rec = P.pack_side(topic, t_ns, payload)
        self._send_raw(rec)

    def recv_side(self, timeout: float | None = None):
        """Monitor clients: next ``(topic, t_s, payload)`` side-channel record, or None on timeout."""
        rec = self.recv_side_json(timeout)
        return None if rec is None else rec[:3]

    def recv_side_json(self, timeout: float | None = None):
        """`recv_side` with the record's JSON text as sent: ``(topic, t_s, payload, json_bytes)``
        (a recorder writes those bytes when they are what it would write itself)."""
        if not self._monitor:
            raise RuntimeError("hilsim recv_side: this bus was opened without monitor=True")
        if not self._wait_for(self._side, timeout):
            return None
        topic, t_ns, raw, *payload = self._side.popleft()     # payload: a `P.PayloadSide`'s (lane)
        raw = bytes(raw)
        return topic, t_ns / 1e9, payload[0] if payload else P.unpack_json(raw), raw

    def server_stats(self, timeout: float = 5.0) -> dict:
        """The server's statistics (see :meth:`hil_sim.bus.server.BusServer.snapshot`)."""
        self._send_raw(P.pack(P.STATS), now=True)
        if not self._wait_for(self._replies, timeout):
            raise can.CanOperationError(f"hilsim bus server did not answer a stats request in {timeout:g} s")
        return self._replies.popleft()["stats"]

    # ------------------------------------------------------------ lifecycle
    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()                 # marks the bus shut down: readers in other threads return
        try:
            if not self._closed and not self._lost:
                with self._send_lock:
                    self._in_tick = False
                    pending, self._txbuf, self._txbuf_len = self._txbuf, [], 0
                    if self._lane:
                        self._sock.send_items(pending + [P.pack(P.BYE)])
                    else:
                        self._sock.sendall(b"".join(pending) + P.pack(P.BYE))
            self._sock.shutdown(socket.SHUT_RDWR)   # wakes a thread blocked in select/recv
        except OSError:
            pass
        self._sock.close()

    @staticmethod
    def _detect_available_configs():
        out = []
        folder = socket_dir()
        try:
            check_dir(folder)
            entries = sorted(folder.glob("*.sock"))
        except (OSError, SocketSecurityError):
            return out
        for path in entries:
            try:
                if not check_socket_file(path):
                    continue
            except SocketSecurityError:
                continue
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(0.2)
            try:
                s.connect(str(path))
                out.append({"interface": "hilsim", "channel": channel_of(path)})
            except OSError:
                pass
            finally:
                s.close()
        return out


def _cannot_send(can_id: int, exc: P.ProtocolError) -> ValueError:
    """The error of a frame `P.check_frame` refuses to send (python-can raises ValueError)."""
    return ValueError(f"hilsim bus: cannot send {can_id:#x}: {exc}")


def _filters_json(filters) -> list | None:
    if not filters:
        return None
    out = []
    for f in filters:
        item = {"can_id": int(f["can_id"]), "can_mask": int(f["can_mask"])}
        if "extended" in f:
            item["extended"] = bool(f["extended"])
        out.append(item)
    return out
