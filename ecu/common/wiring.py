"""One ECU's three parts on its runtime: input side -> pure control step -> output side.

`EcuWiring` schedules two tasks at the DBC cycle times of the ECU's messages:
``control`` (read and validate inputs, one controller step, the mode merge, send
the control frames) and ``status`` (send the status frames from the latest
outputs). The mode on the bus is the more severe of the controller's mode and the
runtime's (RX supervision) mode (`ecu.common.modes.merge_control_mode`). The
controller step alone is timed under ``step_label`` (the ``steps`` of the
``task_stats`` event), the whole task as ``control``. The VCU and the MCUs
(`ecu.vcu.process`, `ecu.mcu.process`) are subclasses that name their parts.
"""
from __future__ import annotations

import logging
from typing import Any, Callable

from ecu.common.modes import merge_control_mode


class EcuWiring:
    """``inputs.read(now_s)`` -> ``controller.step(inputs)`` -> ``send_control(outputs)``.

    ``control_message`` / ``status_message``: the DBC messages whose cycle times are
    the task periods; ``mode_field``: the outputs' mode attribute (``vcu_mode``,
    ``mcu_mode``) that gets the merged mode; ``send_control`` / ``send_status``:
    the output side's senders."""

    def __init__(self, rt, controller, inputs, outputs: Any, *, control_message: str, status_message: str,
                 step_label: str, mode_field: str, send_control: Callable[[Any], None],
                 send_status: Callable[[Any], None], initial_outputs: Any,
                 log: logging.Logger) -> None:
        self.rt = rt
        self.controller = controller
        self.inputs = inputs
        self.outputs = outputs
        self.last_out = initial_outputs
        self.last_inputs = None
        self._step_label = step_label
        self._mode_field = mode_field
        self._send_control = send_control
        self._send_status = send_status
        period = rt.db.get_message_by_name(control_message).cycle_time / 1000.0
        status_period = rt.db.get_message_by_name(status_message).cycle_time / 1000.0
        ts = getattr(controller, "ts_s", None)
        if ts is not None and abs(ts - period) > 1e-9:
            log.warning("controller period %.4f s differs from the DBC cycle time %.4f s of %s",
                        ts, period, control_message)
        rt.every(period, self.control_step, name="control")
        rt.every(status_period, self.status_step, name="status")

    def control_step(self, now_s: float):
        inp = self.inputs.read(now_s)
        with self.rt.measure(self._step_label):
            out = self.controller.step(inp)
        code = int(getattr(out, self._mode_field))
        setattr(out, self._mode_field, merge_control_mode(self.rt.mode, code, now_s))
        self._send_control(out)
        self.last_inputs = inp
        self.last_out = out
        return out

    def status_step(self, now_s: float) -> None:
        self._send_status(self.last_out)
