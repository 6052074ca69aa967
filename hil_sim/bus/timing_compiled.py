"""`exact_frame_bits` compiled with numba, for the medium of a process that runs numba's code
anyway (its host declared it, `hil_sim.core.numba_jit.numba_host`: the in-process bench and the
campaign's forked runs with the plant's compiled path on).

The kernel walks the stuffed region bit by bit (SOF, arbitration and control fields, data,
CRC-15) with the stuffing rule and the CRC register of `hil_sim.bus.timing` (integer
arithmetic only: the same numbers, not an approximation); `compiled_frame_bits` checks it
against the Python `exact_frame_bits` on a fixed set of frames before handing it out (any
difference or failure: None, and the medium keeps the Python form). It takes a frame whose
payload is ``bytes`` and whose id and dlc are in range (every frame the server validated); the
medium passes anything else to the Python form. ``HILSIM_BUS_COMPILED=1|0`` forces it on or
off (default: on in a numba host).
"""
from __future__ import annotations

import logging
import os
import random

from .protocol import F_EXT, F_RTR
from .timing import CRC15_POLY, TAIL_BITS, exact_frame_bits

log = logging.getLogger("hil_sim.bus")
_KERNEL: list = []          # the checked kernel (or None after a failed check), once per process


def _bits(can_id, flags, dlc, data):
    """`exact_frame_bits` of a classic frame with these FRAME flags (`F_EXT`, `F_RTR`; exact
    stuffing, IFS included), bit by bit."""
    is_remote = (flags & F_RTR) != 0
    rtr = 1 if is_remote else 0
    if (flags & F_EXT) != 0:
        base = (can_id >> 18) & 0x7FF
        ext = can_id & 0x3FFFF
        head = (((((base << 2) | 3) << 18 | ext) << 3) | (rtr << 2)) << 4 | (dlc & 0xF)
        width = 39
    else:
        head = (((can_id & 0x7FF) << 3) | (rtr << 2)) << 4 | (dlc & 0xF)
        width = 19
    n = 0 if is_remote else (dlc if dlc < 8 else 8)
    level = 1                   # before SOF: the idle bus (recessive), no run yet
    run = 0
    stuffed = 0
    crc = 0
    in_crc = width + 8 * n      # SOF .. data: the bits the CRC covers
    for i in range(in_crc + 15):
        if i < width:
            b = (head >> (width - 1 - i)) & 1
        elif i < in_crc:
            j = (i - width) >> 3
            byte = data[j] if j < len(data) else 0
            b = (byte >> (7 - ((i - width) & 7))) & 1
        else:                   # the CRC sequence (the register is final here): stuffed, not in the CRC
            b = (crc >> (14 - (i - in_crc))) & 1
        if i < in_crc:
            nxt = b ^ ((crc >> 14) & 1)
            crc = (crc << 1) & 0x7FFF
            if nxt:
                crc ^= CRC15_POLY
        if b == level:
            run += 1
        else:
            level = b
            run = 1
        if run == 5:
            stuffed += 1
            level = 1 - b
            run = 1
    return width + 8 * n + 15 + TAIL_BITS + stuffed


def _check_frames():
    """Frames the kernel must give the Python form's lengths for: every DLC, both formats,
    remote frames, payloads shorter and longer than the DLC, runs of equal bits, random ones."""
    rng = random.Random(20261218)
    out = []
    for ext in (False, True):
        top = 0x1FFFFFFF if ext else 0x7FF
        for dlc in range(16):
            for fill in (0x00, 0xFF, 0x55, 0x0F):
                for can_id in (0, top, 0x155 & top, rng.randrange(top + 1)):
                    data = bytes([fill]) * min(dlc, 8)
                    out.append((can_id, F_EXT if ext else 0, dlc, data))
                    out.append((can_id, (F_EXT if ext else 0) | F_RTR, dlc, data))
            out.append((rng.randrange(top + 1), F_EXT if ext else 0, dlc, bytes(rng.randrange(256) for _ in range(3))))
            out.append((rng.randrange(top + 1), F_EXT if ext else 0, dlc, bytes(rng.randrange(256) for _ in range(12))))
    for _ in range(2000):
        ext = rng.random() < 0.3
        dlc = rng.randrange(9)
        out.append((rng.randrange((0x1FFFFFFF if ext else 0x7FF) + 1),
                    (F_EXT if ext else 0) | (F_RTR if rng.random() < 0.05 else 0), dlc,
                    bytes(rng.randrange(256) for _ in range(dlc))))
    return out


def python_bits(can_id: int, flags: int, dlc: int, data: bytes) -> int:
    """The reference: `exact_frame_bits` of the same frame."""
    return exact_frame_bits(can_id, (flags & F_EXT) != 0, dlc, data, (flags & F_RTR) != 0)


def compiled_default() -> bool:
    """``HILSIM_BUS_COMPILED``: ``1`` on, ``0`` off, unset or ``auto``: on exactly when this
    process's host declared that it runs numba's code anyway (`numba_host`; the rule of the
    VCU's compiled step, ecu/control/coo_fx_compiled.py), never by which module imported numba."""
    v = os.environ.get("HILSIM_BUS_COMPILED", "auto").strip().lower()
    if v in ("", "auto"):
        from hil_sim.core.numba_jit import numba_host

        return numba_host()
    return v not in ("0", "no", "off", "false")


def compiled_frame_bits(compiled: bool | None = None):
    """The compiled ``f(can_id, flags, dlc, data)`` of a classic frame (``flags``: its FRAME flags
    without `F_ERR` / `F_FD`; ``data``: bytes), checked against `exact_frame_bits` once per
    process; None when off (``compiled``, default `compiled_default`), numba fails or the check
    finds a difference."""
    if compiled is None:
        compiled = compiled_default()
    if not compiled:
        return None
    if not _KERNEL:
        kernel = None
        try:
            from hil_sim.core.numba_jit import numba_jit

            k = numba_jit()(_bits)
            if all(k(*f) == python_bits(*f) for f in _check_frames()):
                kernel = k
            else:
                log.warning("compiled frame length differs from the Python form: the Python form runs")
        except Exception as exc:  # noqa: BLE001 - any failure of the compiled path: the Python form
            log.warning("compiled frame length unavailable (%s: %s); the Python form runs", type(exc).__name__, exc)
        _KERNEL.append(kernel)
    return _KERNEL[0]
