"""Stop signals (SIGTERM, SIGINT) for a node's loop: the OS's in a process, a host's in-process.

A node process takes SIGTERM/SIGINT in its main thread (`install` sets the handlers with
`signal.signal` and returns what restores the previous ones). A host that runs several
nodes in one OS thread (the in-process bench, hil_sim/inprocess.py) sets `HOST` in each
node's context to a list: `install` then appends the handler there, and the host calls the
newest one itself, ``handler(signum, None)``, at the point where the node waits, as the
interpreter would run a signal handler in a process. So the node's stop path is the same
code in both modes (`hil_sim.core.process.run_main`, the ECU runtime). Elsewhere (a
non-main thread without a host) no handler is installed.
"""
from __future__ import annotations

import signal
import threading
from contextvars import ContextVar
from typing import Callable

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)

HOST: ContextVar[list | None] = ContextVar("ecu_signal_host", default=None)


def install(handler: Callable) -> Callable[[], None]:
    """Take SIGTERM/SIGINT with ``handler(signum, frame)``; returns the function that undoes it."""
    host = HOST.get()
    if host is not None:
        host.append(handler)

        def restore_host() -> None:
            if handler in host:
                host.remove(handler)
        return restore_host
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}

    def restore() -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)
    return restore
