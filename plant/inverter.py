"""Inverter behaviour of one axle (traction + TV motor): command supervision and safe ramp.

Per received MCU_x_InvCmd the caller passes the E2E verdict (CRC and counter checked by
`plant/io.py`). The inverter follows valid commands with InvMode Torque. It ramps the
torque to zero, rate limited (never a step), when
- no valid command arrived for `cmd_timeout_cycles` command periods (DBC cycle time):
  InvState RampDown, FaultCode CmdTimeout -- or CmdE2E when the missing commands were frames
  that failed the CRC/counter check;
- the MCU commands InvMode RampDown or Safe (InvState RampDown, FaultCode None), or Standby
  while torque is still applied (RampDown, then Standby at zero).
Before the first valid command: Standby, zero torque (a plant with no ECUs sits at rest).
Recovery after valid commands resume: back to Running, the output slews to the command at the
ramp rate, then follows it. Fault hooks: `derate(pct)` (InvState Derated, torque limit scaled)
and `trip()` (InvState Tripped: torque cut at once, latched until `reset()`).

States/codes as the DBC value tables (INV_x_Fb.InvState, INV_x_Fb2.FaultCode).
"""
from __future__ import annotations

STANDBY, RUNNING, DERATED, RAMPDOWN, TRIPPED = 0, 1, 2, 3, 4
FAULT_NONE, FAULT_OVERTEMP, FAULT_TRIP, FAULT_CMD_TIMEOUT, FAULT_CMD_E2E, FAULT_DERATE = 0, 1, 2, 3, 4, 5
MODE_STANDBY, MODE_TORQUE, MODE_RAMPDOWN, MODE_SAFE = 0, 1, 2, 3


def command_cycle_s(db=None) -> float:
    """The DBC cycle time of MCU_x_InvCmd [s] (``db``: a cantools database, default the
    shipped DBC): the period the command timeout counts in."""
    if db is None:
        from hil_sim.core.dbc import load_dbc

        db = load_dbc()
    return db.get_message_by_name("MCU_F_InvCmd").cycle_time / 1000.0


class Inverter:
    def __init__(self, params, cmd_cycle_s: float):
        ip = params.inverter
        self.timeout_s = ip.cmd_timeout_cycles * cmd_cycle_s
        self.trac_rate = ip.trac_ramp_rate_nm_s
        self.tv_rate = ip.tv_ramp_rate_nm_s
        self.trac_max = params.traction_motor.max_torque_nm
        self.tv_max = params.tv_motor.max_torque_nm
        self.reset()

    def reset(self) -> None:
        self.state = STANDBY
        self.fault_code = FAULT_NONE
        self.last_valid_s: float | None = None
        self.last_error_s: float | None = None
        self.mode = MODE_STANDBY
        self.trac_target = 0.0
        self.tv_target = 0.0
        self.trac_out = 0.0
        self.tv_out = 0.0
        self.tracking = True          # output follows the target directly
        self.derate_pct = 0.0
        self.tripped = False
        self.valid_frames = 0
        self.bad_frames = 0
        self.error_run_start_s: float | None = None   # first of the bad frames since the last valid one

    # -- inputs ---------------------------------------------------------------------------
    def receive(self, t_s: float, trac_nm: float, tv_nm: float, inv_mode: int, e2e_ok: bool) -> None:
        """A command frame arrived at t_s (its delivery time)."""
        if not e2e_ok:
            self.bad_frames += 1
            self.last_error_s = t_s
            if self.error_run_start_s is None:
                self.error_run_start_s = t_s
            return
        self.error_run_start_s = None
        self.valid_frames += 1
        self.last_valid_s = t_s
        self.mode = inv_mode
        # max(-m, min(m, x)) spelt out as min and max decide (b if b < a else a; b if b > a else a)
        m = self.trac_max
        x = trac_nm if trac_nm < m else m
        self.trac_target = x if x > -m else -m
        m = self.tv_max
        x = tv_nm if tv_nm < m else m
        self.tv_target = x if x > -m else -m

    def derate(self, pct: float) -> None:
        self.derate_pct = max(0.0, min(100.0, pct))

    def trip(self) -> None:
        self.tripped = True

    def command_faults(self) -> dict[str, float | None]:
        """The inverter's command supervision as DTC conditions: ``{"invalid": t, "lost": t}``
        with the time each began, None when not present. Invalid: the latest command
        frames failed the CRC/counter check (from the first one); lost: no valid command for
        the command timeout."""
        lost = None
        if self.fault_code == FAULT_CMD_TIMEOUT and self.last_valid_s is not None:
            lost = self.last_valid_s + self.timeout_s
        return {"invalid": self.error_run_start_s, "lost": lost}

    # -- 1 ms update ----------------------------------------------------------------------
    def update(self, t_s: float, dt_s: float) -> tuple[float, float]:
        """Torque commands (traction, TV) [N m] for the motors over the next step."""
        if self.tripped:
            self.state, self.fault_code = TRIPPED, FAULT_TRIP
            self.trac_out = self.tv_out = 0.0
            return 0.0, 0.0
        if self.last_valid_s is None:
            timed_out = self.last_error_s is not None
            if not timed_out:
                self.state, self.fault_code = STANDBY, FAULT_NONE
                self.trac_out = self.tv_out = 0.0
                return 0.0, 0.0
        else:
            timed_out = t_s - self.last_valid_s > self.timeout_s + 1e-9
        scale = 1.0 - self.derate_pct / 100.0
        if timed_out or self.mode in (MODE_RAMPDOWN, MODE_SAFE) or (
                self.mode == MODE_STANDBY and (self.trac_out or self.tv_out)):
            if timed_out:
                e2e = self.last_error_s is not None and (self.last_valid_s is None or self.last_error_s > self.last_valid_s)
                self.fault_code = FAULT_CMD_E2E if e2e else FAULT_CMD_TIMEOUT
            else:
                self.fault_code = FAULT_NONE
            self.state = RAMPDOWN
            self.tracking = False
            if not timed_out and self.mode == MODE_STANDBY and not (self.trac_out or self.tv_out):
                self.state = STANDBY
            self.trac_out = _toward(self.trac_out, 0.0, self.trac_rate * dt_s)
            self.tv_out = _toward(self.tv_out, 0.0, self.tv_rate * dt_s)
            return self.trac_out, self.tv_out
        if self.mode == MODE_STANDBY:            # commanded Standby, torque already at zero
            self.state, self.fault_code = STANDBY, FAULT_NONE
            self.trac_out = self.tv_out = 0.0
            return 0.0, 0.0
        trac_t, tv_t = self.trac_target * scale, self.tv_target * scale
        self.state = DERATED if self.derate_pct > 0.0 else RUNNING
        self.fault_code = FAULT_DERATE if self.derate_pct > 0.0 else FAULT_NONE
        if self.tracking:
            self.trac_out, self.tv_out = trac_t, tv_t
        else:   # recovering from a ramp-down: slew to the command, then follow it
            self.trac_out = _toward(self.trac_out, trac_t, self.trac_rate * dt_s)
            self.tv_out = _toward(self.tv_out, tv_t, self.tv_rate * dt_s)
            if self.trac_out == trac_t and self.tv_out == tv_t:
                self.tracking = True
        return self.trac_out, self.tv_out


def _toward(value: float, target: float, max_step: float) -> float:
    if value < target:                   # min(target, value + max_step), spelt out (every step)
        v = value + max_step
        return v if v < target else target
    v = value - max_step                 # max(target, value - max_step)
    return v if v > target else target
