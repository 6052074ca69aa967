"""ECU mode management: normal, degraded, safe, each with its reasons.

Any part of an ECU requests a mode for a named reason (``"imu_timeout"`` ->
degraded, ``"req_timeout"`` -> safe) and withdraws it when the reason ends.
The mode is the most severe one requested (normal when nothing is), so
reactions compose and recover deliberately. Every change of mode calls
``on_change(old, new, reasons, now_s)``; the runtime turns it into an event
and one log line.
"""
from __future__ import annotations

from typing import Callable

MODES = ("normal", "degraded", "safe")
_LEVEL = {m: i for i, m in enumerate(MODES)}

ModeCallback = Callable[[str, str, dict, float], None]


def mode_level(mode: str) -> int:
    """0 normal, 1 degraded, 2 safe."""
    try:
        return _LEVEL[mode]
    except KeyError:
        raise ValueError(f"mode {mode!r}: expected one of {', '.join(MODES)}") from None


class ModeManager:
    """Mode of one ECU from its active reasons. ``latch_safe``: once safe,
    stay safe until `reset` even when the reasons clear."""

    def __init__(self, on_change: ModeCallback | None = None, *, latch_safe: bool = False) -> None:
        self._reasons: dict[str, str] = {}
        self.mode = "normal"
        self.since_s = 0.0
        self.latch_safe = latch_safe
        self._latched = False
        self.on_change = on_change
        self.transitions = 0
        self._batch = 0
        self.frozen = False        # the run has ended (ecu.common.diagnostics.RunWindow): no more changes

    @property
    def level(self) -> int:
        return _LEVEL[self.mode]

    @property
    def reasons(self) -> dict[str, str]:
        """Active reasons -> the mode each requests."""
        return dict(self._reasons)

    def request(self, reason: str, mode: str, active: bool, now_s: float) -> str:
        """Request (``active``) or withdraw ``mode`` for ``reason``; returns the mode. A request
        that leaves the reasons as they are changes nothing and returns at once (callers make
        one every step): outside a batch the mode already follows the reasons, in a batch or
        once frozen there is nothing to evaluate."""
        if mode not in _LEVEL:
            mode_level(mode)                     # raises the ValueError
        want = mode if active and mode != "normal" else None
        reasons = self._reasons
        if reasons.get(reason) == want:
            return self.mode
        if want is None:
            del reasons[reason]
        else:
            reasons[reason] = want
        if self._batch or self.frozen:           # what _evaluate would return (the hot path: a batch)
            return self.mode
        return self._evaluate(now_s)

    def clear(self, reason: str, now_s: float) -> str:
        self._reasons.pop(reason, None)
        return self._evaluate(now_s)

    def reset(self, now_s: float) -> str:
        """Drop every reason and the safe latch."""
        self._reasons.clear()
        self._latched = False
        return self._evaluate(now_s)

    def batch(self, now_s: float) -> "_Batch":
        """Apply several requests as one change (one event listing all reasons):
        ``with mode.batch(now_s): ...``."""
        return _Batch(self, now_s)

    def _evaluate(self, now_s: float) -> str:
        if self._batch or self.frozen:
            return self.mode
        reasons = self._reasons
        level = max(map(_LEVEL.__getitem__, reasons.values())) if reasons else 0
        if self._latched:
            level = _LEVEL["safe"]
        new = MODES[level]
        if new == "safe" and self.latch_safe:
            self._latched = True
        if new != self.mode:
            old = self.mode
            self.mode = new
            self.since_s = now_s
            self.transitions += 1
            if self.on_change is not None:
                self.on_change(old, new, self.reasons, now_s)
        return self.mode


class _Batch:
    """The context of `ModeManager.batch` (a class, not a generator: it runs every control step)."""

    __slots__ = ("manager", "now_s")

    def __init__(self, manager: ModeManager, now_s: float) -> None:
        self.manager, self.now_s = manager, now_s

    def __enter__(self) -> ModeManager:
        self.manager._batch += 1
        return self.manager

    def __exit__(self, *exc) -> None:
        m = self.manager
        m._batch -= 1
        if m._batch == 0:
            m._evaluate(self.now_s)


# The DBC's mode codes (VcuMode / McuMode): 0 Init, 1 Normal, 2 Degraded, 3 Safe.
MODE_TO_CODE = {"normal": 1, "degraded": 2, "safe": 3}
CODE_TO_MODE = {1: "normal", 2: "degraded", 3: "safe"}


def merge_control_mode(mode: "ModeManager", code: int, now_s: float) -> int:
    """The mode code an ECU puts on the bus: the more severe of what its control
    step says (``code``) and what supervision says (``mode``). Init (0) stays while
    both are normal, i.e. before the control step has heard its partners."""
    mode.request("control", CODE_TO_MODE.get(code, "normal"), code in (2, 3), now_s)
    if code == 0 and mode.mode == "normal":
        return 0
    return max(code, MODE_TO_CODE[mode.mode])
