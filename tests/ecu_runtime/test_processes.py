"""VCU/MCU processes with stand-in controllers (tests only), signals, exit codes."""
from __future__ import annotations

import os
import signal
import time

import can
import pytest

from hil_sim.core.tx import TxLayer
from ecu.common.runtime import Runtime
from ecu.mcu import process as mcu_process
from ecu.mcu.state import McuOutputs
from ecu.vcu import process as vcu_process
from ecu.vcu.state import VcuOutputs

from .conftest import FakeClock


class FakeVcuController:
    """Stand-in for VcuController: records inputs, returns a fixed Normal output."""

    ts_s = 0.01

    def __init__(self, mode=1, busy_s=0.0):
        self.inputs = []
        self.mode = mode
        self.busy_s = busy_s                  # a step that takes at least this long

    def step(self, inp):
        if self.busy_s:
            time.sleep(self.busy_s)
        self.inputs.append(inp)
        out = VcuOutputs(vcu_mode=self.mode)
        out.axle["F"].trac_force_target_n = 100.0 * len(self.inputs)
        return out


class FakeMcuController:
    ts_s = 0.010                   # the DBC cycle of MCU_x_InvCmd

    def __init__(self):
        self.inputs = []

    def step(self, inp):
        self.inputs.append(inp)
        return McuOutputs(mcu_mode=1 if inp.req_valid else 0, trac_torque_cmd_nm=1.0)


def _frames_by_name(db, bus):
    out = []
    while (m := bus.recv(timeout=0)) is not None:
        out.append(db.get_message_by_frame_id(m.arbitration_id).name)
    return out


def test_vcu_process_tasks_and_frames(db, bus_pair, clock):
    a, b = bus_pair
    rt = Runtime("VCU", a, clock, db, handle_signals=False)
    ctl = FakeVcuController(busy_s=0.002)
    proc = vcu_process.VcuProcess(rt, ctl, grace_s=1.0)
    rt.run(until_s=0.035)
    assert [round(i.t_s, 3) for i in ctl.inputs] == [0.0, 0.01, 0.02, 0.03]
    names = _frames_by_name(db, b)
    assert names.count("VCU_AxleReq_F") == 4 and names.count("VCU_AxleReq_R") == 4
    assert names.count("VCU_Status") == 2 and names.count("VCU_Long") == 2
    assert names[:5] == ["VCU_AxleReq_F", "VCU_AxleReq_R", "VCU_Status", "VCU_Lateral", "VCU_Long"]
    assert proc.last_out.axle["F"].trac_force_target_n == 400.0
    assert rt.mode.mode == "normal"           # within the start-up grace nothing is lost
    # the runtime times the controller step: every step took at least its 2 ms of work
    st = rt.step_stats()["vcu_step"]
    assert st["count"] == 4
    assert 0.002 <= st["p50_s"] <= st["p99_s"] <= st["max_s"]
    assert rt.publish_task_stats()["steps"]["vcu_step"]["count"] == 4


def test_vcu_mode_on_bus_is_the_more_severe(db, bus_pair):
    a, b = bus_pair
    clock = FakeClock()
    rt = Runtime("VCU", a, clock, db, handle_signals=False)
    front = TxLayer(db, b, "plant")
    # only the front axle talks (its MCU status and inverter feedback), no sensors at all
    rt.every(0.01, lambda t: (front.send("MCU_F_Status", {"McuMode": 1}),
                              front.send("INV_F_Fb", {"InvState": 1})), name="front_axle")
    ctl = FakeVcuController(mode=1)
    proc = vcu_process.VcuProcess(rt, ctl, grace_s=0.02)
    rt.run(until_s=0.05)
    # sensors and rear axle lost after the grace -> degraded, though the controller says Normal
    assert proc.last_out.vcu_mode == 2
    assert rt.mode.mode == "degraded" and "IMU_Data" in rt.mode.reasons
    assert "U0125" in rt.dtc.active()
    modes = [e for e in rt.events if e["kind"] == "mode"]
    assert [(e["previous"], e["mode"]) for e in modes] == [("normal", "degraded")]
    last_status = None
    while (m := b.recv(timeout=0)) is not None:
        if m.arbitration_id == 512:
            last_status = db.decode_message(512, m.data, decode_choices=False)
    assert last_status["VcuMode"] == 2


def test_vcu_both_axles_lost_is_safe(db, bus_pair, clock):
    rt = Runtime("VCU", bus_pair[0], clock, db, handle_signals=False)
    proc = vcu_process.VcuProcess(rt, FakeVcuController(mode=1), grace_s=0.02)
    rt.run(until_s=0.05)
    assert proc.last_out.vcu_mode == 3 and rt.mode.mode == "safe"
    assert {"both_mcus_lost", "both_inverters_lost"} <= set(rt.mode.reasons)
    modes = [e for e in rt.events if e["kind"] == "mode"]
    assert len(modes) == 1 and modes[0]["mode"] == "safe"      # one change, all reasons listed


def test_mcu_process_tasks_and_inputs(db, bus_pair, clock):
    a, b = bus_pair
    rt = Runtime("MCU_R", b, clock, db, handle_signals=False)
    ctl = FakeMcuController()
    mcu_process.McuProcess(rt, ctl, "rear", grace_s=1.0)
    vcu = TxLayer(db, a, "VCU")
    vcu.send("VCU_AxleReq_R", {"ReqMode": 1, "TracForceTarget": 500.0})
    rt.run(until_s=0.04)
    period_s = db.get_message_by_name("MCU_R_InvCmd").cycle_time / 1000.0    # the control task's period
    assert period_s == ctl.ts_s
    assert [round(i.t_s, 4) for i in ctl.inputs] == [0.0, 0.01, 0.02, 0.03, 0.04]
    assert ctl.inputs[0].req_valid and ctl.inputs[0].trac_force_target_n == 500.0
    names = _frames_by_name(db, a)
    assert names.count("MCU_R_InvCmd") == 5 and names.count("MCU_R_Status") == 3      # 10 and 20 ms cycles


def test_sigterm_in_task_stops_run(db, bus_pair, clock):
    def before_run(signum, frame):         # a handler the test owns
        return None
    prev = {sig: signal.signal(sig, before_run) for sig in (signal.SIGTERM, signal.SIGINT)}
    rt = Runtime("VCU", bus_pair[0], clock, db, handle_signals=True)
    n = []

    def task(t):
        n.append(t)
        if len(n) == 2:
            os.kill(os.getpid(), signal.SIGTERM)

    rt.every(0.01, task, name="t")
    try:
        assert rt.run(until_s=10.0) == "signal"
        assert len(n) == 2
        # run() put back the handlers it found (not SIG_DFL, not its own)
        assert signal.getsignal(signal.SIGTERM) is before_run
        assert signal.getsignal(signal.SIGINT) is before_run
    finally:
        for sig, h in prev.items():
            signal.signal(sig, h)


def test_sigterm_interrupts_blocking_wait(db, bus_pair):
    class StuckClock(FakeClock):
        def wait_until(self, t_s):
            if t_s > 0.015:
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(5.0)           # the barrier never opens; the signal must end the wait
            return super().wait_until(t_s)

    rt = Runtime("VCU", bus_pair[0], StuckClock(), db, handle_signals=True)
    rt.every(0.01, lambda t: None, name="t")
    t0 = time.monotonic()
    assert rt.run() == "signal"
    assert time.monotonic() - t0 < 4.0


def _patch_controllers(monkeypatch):
    monkeypatch.setattr(vcu_process, "build_controller", lambda args, nvm=None: FakeVcuController())
    monkeypatch.setattr(mcu_process, "build_controller", lambda args, nvm=None: FakeMcuController())


def test_main_wall_clock_on_virtual_interface(monkeypatch, capsys):
    _patch_controllers(monkeypatch)
    assert vcu_process.main(["-i", "virtual", "-c", "proc-a", "--clock", "wall",
                             "--until", "0.05"]) == 0
    assert mcu_process.main(["--axle", "front", "-i", "virtual", "-c", "proc-a",
                             "--clock", "wall", "--until", "0.05"]) == 0


def test_main_virtual_clock_needs_hilsim(monkeypatch, capsys):
    _patch_controllers(monkeypatch)
    assert vcu_process.main(["-i", "virtual", "-c", "proc-b", "--until", "0.05"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "clock_wait" in err[0]


def test_main_bus_cannot_be_opened(monkeypatch, capsys):
    _patch_controllers(monkeypatch)

    def refuse(**kw):
        raise can.CanInitializationError("no hilsim bus server on channel 'x' (socket /tmp/x): "
                                         "start one with 'hil-sim bus -c x'")

    monkeypatch.setattr("hil_sim.core.busargs.can.Bus", refuse)
    assert mcu_process.main(["--axle", "rear", "-c", "x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["ecu.mcu: cannot open bus hilsim:x: no hilsim bus server on channel 'x' "
                   "(socket /tmp/x): start one with 'hil-sim bus -c x'"]


def test_main_exits_0_when_bus_goes_away(monkeypatch, caplog):
    _patch_controllers(monkeypatch)

    class VanishingBus:
        """A clocked bus whose server disappears after 3 ticks."""

        def __init__(self):
            self.t = 0.0
            self.n = 0
            self.side = []

        def clock_wait(self, t):
            self.n += 1
            if self.n > 3:
                raise can.CanOperationError("hilsim bus server on channel 'x' shut down")
            self.t = t
            return t

        def recv(self, timeout=None):
            return None

        def send(self, msg):
            pass

        def publish_side(self, topic, payload):
            self.side.append(payload)

        def shutdown(self):
            pass

    bus = VanishingBus()
    monkeypatch.setattr("ecu.common.process.open_bus", lambda args, **kw: bus)
    with caplog.at_level("INFO"):
        assert mcu_process.main(["--axle", "front"]) == 0
    assert [p["kind"] for p in bus.side] == ["process_start"]
    text = caplog.text
    # the side channel went with the bus: the final events are logged instead
    assert '"kind": "task_stats"' in text and '"kind": "process_stop"' in text
    assert "bus went away" in text and "shut down" in text


def test_vcu_options_precedence(tmp_path):
    args = vcu_process.build_parser().parse_args(
        ["--scenario-ecu", '{"controller": "smc", "slip_control": false, "tv_enable": false, '
                           '"mz_ftv_surface": "nonlinear"}', "--controller", "flc"])
    o = vcu_process.options_from_args(args)
    assert (o.controller, o.slip_control, o.tv_enable, o.fx_adjust, o.mz_ftv_surface) == \
        ("flc", False, False, True, "nonlinear")
    f = tmp_path / "ecu.json"
    f.write_text('{"yaw_ref_limit": false}')
    o = vcu_process.options_from_args(vcu_process.build_parser().parse_args(["--scenario-ecu", str(f)]))
    assert o.yaw_ref_limit is False and o.controller == "wosa"
    with pytest.raises(vcu_process.EcuInputError, match="invalid JSON"):
        vcu_process.options_from_args(vcu_process.build_parser().parse_args(["--scenario-ecu", "{nope"]))
    with pytest.raises(vcu_process.EcuInputError, match='slip_control: expected true or false, got "yes"'):
        vcu_process.options_from_args(vcu_process.build_parser().parse_args(
            ["--scenario-ecu", '{"slip_control": "yes"}']))
    with pytest.raises(vcu_process.EcuInputError, match="tv: expected one of the keys controller"):
        vcu_process.options_from_args(vcu_process.build_parser().parse_args(["--scenario-ecu", '{"tv": false}']))
    with pytest.raises(vcu_process.EcuInputError, match='mz_ftv_surface: expected "linear"'):
        vcu_process.options_from_args(vcu_process.build_parser().parse_args(
            ["--scenario-ecu", '{"mz_ftv_surface": "steep"}']))


def test_sigterm_during_startup_exits_4(monkeypatch, capsys):
    def slow_build(args, nvm=None):
        os.kill(os.getpid(), signal.SIGTERM)      # e.g. the bench stops while fuzzy tables build
        time.sleep(5.0)
        return FakeVcuController()

    monkeypatch.setattr(vcu_process, "build_controller", slow_build)
    before = signal.getsignal(signal.SIGTERM)
    assert vcu_process.main(["-i", "virtual", "-c", "proc-c", "--clock", "wall"]) == 4
    assert capsys.readouterr().err.strip().splitlines() == ["ecu.vcu: stopped (SIGTERM)"]
    assert signal.getsignal(signal.SIGTERM) is before
