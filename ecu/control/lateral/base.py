"""The interface every lateral (yaw-moment) controller implements (docs/interfaces.md §4).

A controller maps one `LateralState` (estimated and measured states, the
yaw-rate reference and its next value / derivative, the front wheel angle and
the task period) to a yaw moment Mz [N m] about the CG, positive
counter-clockwise seen from above (ISO 8855). Controllers are pure: no I/O and
no clock. Diagnostics are functions of the inputs alone: ``last_iterations``
(solver iterations, 0 for the closed-form laws) and ``last_status``.
"""
from __future__ import annotations

from dataclasses import dataclass

STATUS_OK = "ok"
STATUS_LATE = "late"
STATUS_FAILED = "failed"
STATUS_FALLBACK = "fallback"


@dataclass
class LateralState:
    vx_m_s: float
    vy_m_s: float
    yaw_rate_rad_s: float
    yaw_rate_ref_rad_s: float
    yaw_rate_ref_next_rad_s: float      # y*_{k+1}
    yaw_rate_ref_dot_rad_s2: float
    delta_rad: float                    # front wheel steering angle
    ts_s: float                         # task period
    ay_m_s2: float | None = None        # measured lateral acceleration (IMU), None = unknown


class LateralController:
    """Base class: ``step(x) -> Mz [N m]``; ``reset()``; diagnostics."""

    name: str = "base"

    def __init__(self) -> None:
        self.last_iterations: int = 0
        self.last_status: str = STATUS_OK

    def reset(self) -> None:
        self.last_iterations = 0
        self.last_status = STATUS_OK

    def step(self, x: LateralState) -> float:  # pragma: no cover - interface
        raise NotImplementedError
