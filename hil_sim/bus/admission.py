"""Admission to the bus server: the secured listening socket and who may connect as what.

`AdmissionMixin` (a part of `hil_sim.bus.server.BusServer`): the socket folder and file
are checked (owner, mode, no symlink; :mod:`hil_sim.bus.security`), a stale socket of a
dead server is removed, the socket is made 0600 (0660 with ``allow_group``) and the
control token is written next to it; every connection passes the peer check
(``SO_PEERCRED``: this user or ``allow_group``), the client limit and the HELLO deadline
(`_add_peer`, also for the in-process links of :mod:`hil_sim.bus.local`); its HELLO then
fixes its role (participant, monitor, recorder, control), its trust (the token) and its
unique node name (`_on_hello`). Out of file descriptors, accepting pauses with a back-off.
"""
from __future__ import annotations

import errno
import os
import selectors
import socket
import time

from . import protocol as P
from .peer import Peer
from .security import (SocketSecurityError, check_dir, check_socket_file, peer_allowed, peer_credentials,
                       token_matches, write_token)

HELLO_TIMEOUT_S = 5.0               # a connection must say HELLO within this time
ROLES = ("participant", "monitor", "recorder", "control")


class BusServerError(RuntimeError):
    """The server cannot start (socket in use, bad configuration)."""


class BusSecurityError(BusServerError):
    """The socket folder or file is not safe to use (one line; nothing was touched)."""


class AdmissionMixin:
    """The listening socket, accepting, and the HELLO of a new connection (see the module docstring)."""

    def _bind(self) -> None:
        path = self.path
        try:
            check_dir(path.parent, create=True, group=self.allow_group)
            exists = check_socket_file(path, server=True)
        except (SocketSecurityError, FileNotFoundError) as exc:
            raise BusSecurityError(str(exc)) from None
        if exists:
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            probe.settimeout(0.5)
            try:
                probe.connect(str(path))
            except (ConnectionRefusedError, FileNotFoundError):      # nobody listens: a dead server's
                self.log.info("removing stale socket %s", path)
                try:
                    path.unlink()
                except FileNotFoundError:
                    pass
            except OSError as exc:
                probe.close()
                raise BusServerError(f"socket {path} exists and cannot be probed: "
                                     f"{exc.strerror or exc}") from None
            else:
                raise BusServerError(f"a hilsim bus server is already running on channel "
                                     f"'{self.channel}' (socket {path})")
            finally:
                probe.close()
        lst = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            lst.bind(str(path))
        except OSError as exc:
            lst.close()
            raise BusServerError(f"cannot bind hilsim socket {path}: {exc.strerror or exc}") from None
        try:
            os.chmod(path, 0o660 if self._group_gid is not None else 0o600)
            if self._group_gid is not None:
                os.chown(path, -1, self._group_gid)
            self._inode = os.stat(path).st_ino
            self._token = write_token(path)
        except OSError as exc:
            lst.close()
            raise BusServerError(f"cannot secure hilsim socket {path}: {exc.strerror or exc}") from None
        lst.listen(128)
        lst.setblocking(False)
        self._listener = lst
        # select(2) has microsecond timeouts (epoll: milliseconds), which the wall clock needs
        # to deliver a frame at the end of its transmission; a bus has few clients.
        self._sel = selectors.SelectSelector() if self.clock == "wall" else selectors.DefaultSelector()
        self._sel.register(lst, selectors.EVENT_READ, None)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._mono0_ns = time.monotonic_ns()
        self.log.info("hilsim bus '%s' on %s: %s clock, %s", self.channel, path, self.clock,
                      f"{self.bitrate} bit/s" if self.bitrate else "unlimited bitrate")

    def _log_limited(self, key: str, msg: str, *args) -> None:
        """A warning at most once a second per ``key`` (with the count of the ones left out)."""
        now = time.monotonic()
        entry = self._log_times.setdefault(key, [-1e9, 0])
        if now - entry[0] >= 1.0:
            more = f" ({entry[1]} more like it)" if entry[1] else ""
            self.log.warning(msg + more, *args)
            entry[0], entry[1] = now, 0
        else:
            entry[1] += 1

    def _housekeeping(self, now: float) -> None:
        """Twice a second: connections that never said HELLO, a paused accept loop."""
        self._next_housekeeping = now + 0.5
        for c in [c for c in self._clients.values() if not c.hello and now > c.hello_deadline]:
            self._drop(c, f"no HELLO within {self.hello_timeout_s:g} s")
        self._resume_accept(now)

    def _resume_accept(self, now: float) -> None:
        if self._accept_paused_until is not None and now >= self._accept_paused_until:
            self._accept_paused_until = None
            self._sel.register(self._listener, selectors.EVENT_READ, None)

    def _pause_accept(self, exc: OSError) -> None:
        """Out of file descriptors (or memory): stop accepting for a while instead of spinning."""
        self._accept_backoff_s = min(1.0, max(0.05, 2 * self._accept_backoff_s))
        self._log_limited("accept", "accept failed (%s): not accepting for %.2f s", exc.strerror or exc,
                          self._accept_backoff_s)
        self._sel.unregister(self._listener)
        self._accept_paused_until = time.monotonic() + self._accept_backoff_s
        self._next_housekeeping = min(self._next_housekeeping, self._accept_paused_until)

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    self._pause_accept(exc)
                else:
                    self._log_limited("accept-other", "accept failed: %s", exc)
                return
            self._accept_backoff_s = 0.0
            try:
                pid, uid, gid = peer_credentials(sock)
            except OSError:
                sock.close()
                continue
            sock.setblocking(False)
            self._add_peer(sock, pid, uid, gid)

    def _add_peer(self, sock, pid: int, uid: int, gid: int, register: bool = True) -> Peer | None:
        """Admit a new connection (None when refused: the socket is closed): a socket from the
        listener with its ``SO_PEERCRED`` credentials, or (``register=False``) the server end of
        an in-process link (:mod:`hil_sim.bus.local`), which the selector never sees and whose
        credentials are this process's own. Both pass the same checks: peer, client limit, HELLO
        deadline; roles, token and record limits follow in `_feed`/`_on_hello` for both alike."""
        if not peer_allowed(uid, gid, self._group_gid):
            self.refused_connections += 1
            self._log_limited("peer", "refused a connection from uid %d (pid %d): not this user%s",
                              uid, pid, f" nor group {self.allow_group}" if self.allow_group else "")
            sock.close()
            return None
        if len(self._clients) >= self.max_clients:
            self.refused_connections += 1
            self._log_limited("clients", "refused a connection (pid %d): %d clients already (max_clients)",
                              pid, len(self._clients))
            sock.close()
            return None
        cid = self._next_cid
        while cid in self._clients:            # ids wrap after 65534 connections
            cid = (cid % 0xFFFE) + 1
        self._next_cid = (cid % 0xFFFE) + 1
        c = Peer(sock, cid)
        c.uid, c.pid = uid, pid
        c.hello_deadline = time.monotonic() + self.hello_timeout_s
        self._next_housekeeping = min(self._next_housekeeping, c.hello_deadline + 1e-3)
        self._clients[cid] = c
        if register and not self._reads_paused:
            self._sel.register(sock, selectors.EVENT_READ, c)
        return c

    def _refuse(self, c: Peer, reason: str) -> None:
        """Answer a HELLO with an error (the client shows it as one line) and close."""
        c.chunks.append(P.pack_json(P.REPLY, {"ok": False, "error": reason}))
        self._flush(c)
        self._drop(c, f"refused: {reason}")

    def _on_hello(self, c: Peer, h: dict) -> None:
        if not isinstance(h, dict):
            raise P.ProtocolError("HELLO body is not an object")
        flags = {}
        for key in ("clocked", "monitor", "lossless", "receive_own"):
            v = h.get(key, False)
            if not isinstance(v, bool):
                raise P.ProtocolError(f"HELLO {key}: expected true or false")
            flags[key] = v
        pid = h.get("pid")
        if pid is not None and (type(pid) is not int or not 0 < pid < 2**31):
            raise P.ProtocolError("HELLO pid: expected a process id")
        role = h.get("role", "can")
        if role not in ROLES and role != "can":
            raise P.ProtocolError(f"HELLO role {str(role)[:20]!r}: expected one of {', '.join(ROLES)}")
        monitor, lossless, clocked = flags["monitor"], flags["lossless"], flags["clocked"]
        if role == "can":                    # the flags say what the client is
            role = ("recorder" if monitor and lossless and not clocked else "participant" if clocked
                    else "monitor" if monitor else "participant")
        elif role == "monitor":
            monitor, lossless, clocked = True, False, False
        elif role == "recorder":
            monitor, lossless, clocked = True, True, False
        c.trusted = token_matches(self._token, h.get("token"))
        c.role = role
        c.pid = pid if pid is not None else c.pid
        filters = P.parse_filters(h.get("filters"))
        name = h.get("node") or None
        if name is not None:
            P.check_node_name(name)
        if role == "control":
            if not c.trusted:
                self._refuse(c, "a control connection needs the channel's token (readable by the "
                                "server's user only)")
                return
            c.node = f"{name or 'control'}#{c.cid}"
        else:
            if name is None:
                name = f"client-{c.pid}" if c.pid else f"conn-{c.cid}"
                if name in self._names:
                    name = f"{name}-{c.cid}"
            old = self._names.get(name)
            if old is not None and old.cid in self._clients and old.fd >= 0:   # an in-process link has no backlog
                arrival = self._arrival_ns
                self._read(old)              # a goodbye or disconnect it sent is read first
                self._arrival_ns = arrival
            if name in self._names:
                self._refuse(c, f"node name {name!r} is in use on channel '{self.channel}'")
                return
            c.node = name
            self._names[name] = c
        c.hello = True
        c.monitor = monitor and role != "control"
        c.lossless = lossless and c.monitor
        c.receive_own = flags["receive_own"]
        c.clocked = clocked and role != "control"
        c.filters = filters
        self._update_limits()
        welcome = {"channel": self.channel, "clock": self.clock, "bitrate": self.bitrate, "id": c.cid,
                   "node": c.node, "role": role, "control": c.trusted, "t_ns": self.bus_time_ns(),
                   "mono0_ns": self._mono0_ns, "version": 1}
        c.chunks.append(P.pack_json(P.WELCOME, welcome))
        if role != "control":
            self._nodes[c.cid] = c.node
            rec = P.pack(P.NODE, P.U16.pack(c.cid) + c.node.encode())
            for other in self._can_clients:
                self._push_control(other, rec)
            for cid, name in self._nodes.items():
                c.chunks.append(P.pack(P.NODE, P.U16.pack(cid) + name.encode()))
            self._can_clients.append(c)
            self._routes.clear()
            if c.monitor:
                self._monitors.append(c)
            if c.lossless:
                self._lossless.append(c)
            if c.clocked and self.clock == "virtual":
                self.vclock.join(c.cid, time.monotonic())
        self._dirty[c] = None
        self.log.info("client %s connected (%s%s%s%s)", c.node, role, ", clocked" if c.clocked else "",
                      ", monitor" if c.monitor else "", ", control token" if c.trusted else "")
        self.event("client_connected", node=c.node, client=c.cid, role=role, clocked=c.clocked,
                   monitor=c.monitor)
