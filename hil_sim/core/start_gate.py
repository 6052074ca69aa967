"""The wall clock's start barrier between the bench and the plant (``--start-gate READY,GO``).

On the virtual clock the bus server holds time 0 until every participant has joined. On the
wall clock nothing holds time: the plant's manoeuvre starts (its time 0) when its loop starts.
So the bench starts every process at once and gives the plant two pipe ends: the plant, once
built and on the bus, writes one byte to READY and blocks on GO; the bench writes GO once every
ECU sends on the bus too (`hil_sim.bench.launch`). A plant that is up before the ECUs (or an
ECU that is late) waits; the run never has ECUs without a vehicle at its start, nor a vehicle
whose ECUs are not running yet. Works on any interface (socketcan, hardware): the gate is two
pipes between local processes, not the bus.
"""
from __future__ import annotations

import os

READY, GO = b"r", b"g"


class StartGateError(ValueError):
    """A malformed ``--start-gate`` value."""


def parse_gate(text: str) -> tuple[int, int]:
    """``"READY,GO"`` (two inherited file descriptors) -> (ready_fd, go_fd)."""
    try:
        ready, go = (int(x) for x in text.split(","))
    except ValueError:
        raise StartGateError(f"--start-gate {text!r}: expected READY,GO (two file descriptors)") from None
    if ready < 0 or go < 0:
        raise StartGateError(f"--start-gate {text!r}: file descriptors must be >= 0")
    return ready, go


def pass_gate(text: str) -> bool:
    """Plant side: say ready, then block until the bench says go. True: go; False: the bench
    went away (its end of GO closed without a byte) and the run must not start."""
    ready_fd, go_fd = parse_gate(text)
    try:
        os.write(ready_fd, READY)
    except OSError as exc:
        raise StartGateError(f"--start-gate: cannot signal ready on fd {ready_fd}: {exc.strerror}") from None
    finally:
        _close(ready_fd)
    try:
        got = os.read(go_fd, 1)          # blocks; SIGTERM interrupts it (hil_sim.core.process)
    except OSError as exc:
        raise StartGateError(f"--start-gate: cannot read go on fd {go_fd}: {exc.strerror}") from None
    finally:
        _close(go_fd)
    return got == GO


def _close(fd: int) -> None:
    try:
        os.close(fd)
    except OSError:
        pass
