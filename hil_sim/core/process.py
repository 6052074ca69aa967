"""The process and command skeleton: one-line errors, SIGTERM/SIGINT, exit status.

Every `hil-sim` command, ECU process and the plant process runs its body through
`run_main`: a `CommandError` (bad input, a bus that cannot be opened, ...) becomes
one line ``prog: message`` on stderr and its exit status; SIGTERM and SIGINT
outside a loop that handles them itself raise `Stopped` and end with
`EXIT_STOPPED` after the body's ``finally`` clauses have run (clean shutdown).
Loops that must finish their step first (the ECU runtime, the bench supervisor)
install their own handlers while they run and report the stop themselves.
"""
from __future__ import annotations

import signal
import sys
from typing import Callable

from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_STOPPED
from hil_sim.core.signals import install as install_stop_handler


class CommandError(Exception):
    """A failure reported in one line with an exit status (default: bad input)."""

    def __init__(self, message: str, code: int = EXIT_BAD_INPUT) -> None:
        super().__init__(message)
        self.code = code


class Stopped(BaseException):
    """SIGTERM/SIGINT arrived where nothing else handles it (a BaseException, like
    KeyboardInterrupt, so that ``except Exception`` does not swallow it)."""


def one_line(value) -> str:
    """The first line of a message or exception (an empty one: the exception's type)."""
    text = str(value).strip()
    if text:
        return text.splitlines()[0]
    return type(value).__name__ if isinstance(value, BaseException) else ""


def error(prog: str, value) -> None:
    """Print ``prog: <first line>`` on stderr."""
    print(f"{prog}: {one_line(value)}", file=sys.stderr)


def _raise_stopped(signum, frame) -> None:
    raise Stopped(signal.Signals(signum).name)


def run_main(prog: str, body: Callable[[], int | None]) -> int:
    """Run ``body()`` as the main of ``prog``; returns its exit status.

    While the body runs, SIGTERM and SIGINT raise `Stopped` (the previous handlers
    come back afterwards); `Stopped` and `KeyboardInterrupt` give `EXIT_STOPPED`,
    `CommandError` its own status, each with one line on stderr."""
    restore = install_stop_handler(_raise_stopped)    # the OS's signals, or an in-process host's
    try:
        return int(body() or 0)
    except CommandError as exc:
        error(prog, exc)
        return exc.code
    except (Stopped, KeyboardInterrupt) as exc:
        error(prog, f"stopped ({'SIGINT' if isinstance(exc, KeyboardInterrupt) else exc})")
        return EXIT_STOPPED
    finally:
        restore()
