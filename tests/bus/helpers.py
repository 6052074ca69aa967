"""Helpers for the bus tests that start OS processes."""
from __future__ import annotations

import os
import signal
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
HELPER = Path(__file__).with_name("participant.py")


def default_sigint() -> None:
    """``preexec_fn`` of a tool the test stops with SIGINT, as Ctrl-C in a terminal would: a
    child inherits an ignored SIGINT (pytest run as a non-interactive shell's background job),
    and Python then installs no KeyboardInterrupt handler (a stock tool would not stop)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def subprocess_env() -> dict:
    """The environment for child processes: this checkout first on the path, same socket folder."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env
