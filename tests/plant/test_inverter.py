"""Inverter command supervision (plant/inverter.py): timeout / E2E failure ramp the torque to
zero with a rate limit (never a step) and report RampDown + CmdTimeout / CmdE2E."""
import pytest

from plant.inverter import (FAULT_CMD_E2E, FAULT_CMD_TIMEOUT, FAULT_NONE, MODE_SAFE, MODE_TORQUE,
                            RAMPDOWN, RUNNING, STANDBY, TRIPPED, Inverter, command_cycle_s)

DT = 0.001
CYCLE_S = command_cycle_s()                     # MCU_x_InvCmd in the DBC: 10 ms
CYCLE_STEPS = round(CYCLE_S / DT)


def _run(inv, t0, t1, send=None):
    out = []
    k = int(round(t0 / DT))
    while k * DT < t1 - 1e-12:
        t = k * DT
        if send and k % CYCLE_STEPS == 0:
            send(inv, t)
        out.append(inv.update(t, DT))
        k += 1
    return out


def test_no_commands_means_standby_and_zero_torque(params):
    inv = Inverter(params, CYCLE_S)
    out = _run(inv, 0.0, 1.0)
    assert inv.state == STANDBY and inv.fault_code == FAULT_NONE
    assert all(o == (0.0, 0.0) for o in out)


def test_timeout_ramps_down_without_step(params):
    inv = Inverter(params, CYCLE_S)
    good = lambda inv, t: inv.receive(t, 200.0, 10.0, MODE_TORQUE, True)
    out = _run(inv, 0.0, 0.5, good)
    assert inv.state == RUNNING and out[-1] == (200.0, 10.0)
    out = _run(inv, 0.5, 1.0)              # commands stop one cycle before 0.5 s
    assert inv.state == RAMPDOWN and inv.fault_code == FAULT_CMD_TIMEOUT
    trac = [o[0] for o in out]
    steps = [a - b for a, b in zip([200.0] + trac, trac)]
    assert max(steps) <= params.inverter.trac_ramp_rate_nm_s * DT + 1e-9
    assert trac[-1] < 200.0 - 100.0     # it did ramp down
    # the ramp starts only after cmd_timeout_cycles (3 x 10 ms) without a command
    first_drop = next(i for i, v in enumerate(trac) if v < 200.0)
    timeout_steps = params.inverter.cmd_timeout_cycles * CYCLE_STEPS
    assert timeout_steps <= first_drop + CYCLE_STEPS <= timeout_steps + 7
    out = _run(inv, 1.0, 1.5)
    assert out[-1] == (0.0, 0.0)


def test_e2e_failures_ramp_down_with_cmd_e2e(params):
    inv = Inverter(params, CYCLE_S)
    _run(inv, 0.0, 0.2, lambda inv, t: inv.receive(t, 100.0, 0.0, MODE_TORQUE, True))
    out = _run(inv, 0.2, 0.6, lambda inv, t: inv.receive(t, 250.0, 0.0, MODE_TORQUE, False))
    assert inv.state == RAMPDOWN and inv.fault_code == FAULT_CMD_E2E
    assert out[-1][0] < 100.0 and all(o[0] <= 100.0 for o in out)   # bad frames never applied
    # recovery: valid commands again -> Running, slewing to the command, no step
    out = _run(inv, 0.6, 1.0, lambda inv, t: inv.receive(t, 150.0, 0.0, MODE_TORQUE, True))
    assert inv.state == RUNNING and inv.fault_code == FAULT_NONE
    trac = [o[0] for o in out]
    assert max(b - a for a, b in zip(trac, trac[1:])) <= params.inverter.trac_ramp_rate_nm_s * DT + 1e-9
    assert trac[-1] == pytest.approx(150.0)


def test_safe_mode_command_ramps_and_trip_cuts(params):
    inv = Inverter(params, CYCLE_S)
    _run(inv, 0.0, 0.1, lambda inv, t: inv.receive(t, 100.0, 5.0, MODE_TORQUE, True))
    _run(inv, 0.1, 0.2, lambda inv, t: inv.receive(t, 100.0, 5.0, MODE_SAFE, True))
    assert inv.state == RAMPDOWN and inv.fault_code == FAULT_NONE and inv.trac_out < 100.0
    inv.trip()
    assert inv.update(0.2, DT) == (0.0, 0.0) and inv.state == TRIPPED


def test_standby_command_ramps_then_standby(params):
    from plant.inverter import MODE_STANDBY
    inv = Inverter(params, CYCLE_S)
    _run(inv, 0.0, 0.1, lambda inv, t: inv.receive(t, 100.0, 0.0, MODE_TORQUE, True))
    out = _run(inv, 0.1, 0.5, lambda inv, t: inv.receive(t, 100.0, 0.0, MODE_STANDBY, True))
    trac = [o[0] for o in out]
    assert max(a - b for a, b in zip([100.0] + trac, trac)) <= params.inverter.trac_ramp_rate_nm_s * DT + 1e-9
    assert trac[-1] == 0.0 and inv.state == STANDBY
