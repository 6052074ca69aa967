"""Claiming a channel for one bench, atomically: an exclusive ``flock`` on
``<socket folder>/<channel>.bench.lock``, taken before anything of the bench starts
(the bus server, the recorder, the faults) and held for the bench's lifetime.

Two benches started at the same instant on one channel: the kernel gives the lock to
one; the other gets `ChannelBusy` and exits 3 with one line before it has opened a
single connection, so nothing of it reaches the first bench's bus. The lock goes
with the process (a killed bench leaves no stale claim); the file itself stays (an
unlink would race with the next bench's open). The socket folder is checked
(owner, mode, no symlink) by `hil_sim.bus.security.check_dir`, as the server does.
"""
from __future__ import annotations

import fcntl
import os
import re
from pathlib import Path

LOCK_SUFFIX = ".bench.lock"


class ChannelBusy(RuntimeError):
    """Another bench holds the channel."""


class ChannelClaimError(ValueError):
    """The lock file cannot be made (bad folder, bad channel name)."""


def lock_path(interface: str, channel: str) -> Path:
    """The claim file of ``channel`` (hilsim: next to its socket; other interfaces:
    ``<interface>-<channel>`` in the same private folder)."""
    from hil_sim.bus.paths import socket_dir

    name = channel if interface == "hilsim" else f"{interface}-{channel}"
    return socket_dir() / (re.sub(r"[^A-Za-z0-9_.\-]", "_", name) + LOCK_SUFFIX)


class ChannelClaim:
    """``with ChannelClaim(interface, channel):`` the channel is this bench's."""

    def __init__(self, interface: str, channel: str):
        self.path = lock_path(interface, channel)
        self.channel = channel
        self._fd = -1

    def acquire(self) -> "ChannelClaim":
        from hil_sim.bus.security import SocketSecurityError, check_dir

        try:
            check_dir(self.path.parent, create=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o600)
        except (SocketSecurityError, OSError) as exc:
            raise ChannelClaimError(f"cannot claim channel {self.channel!r} ({self.path}): "
                                    f"{getattr(exc, 'strerror', None) or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_pid(fd)
            os.close(fd)
            who = f" (pid {holder})" if holder else ""
            raise ChannelBusy(f"channel {self.channel!r} is in use: another bench{who} holds it; "
                              f"choose another with -c") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            try:
                fcntl.flock(fd, fcntl.LOCK_UN)
            finally:
                os.close(fd)

    def __enter__(self) -> "ChannelClaim":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode(errors="replace").strip()
        return int(text) if text else None
    except (OSError, ValueError):
        return None
