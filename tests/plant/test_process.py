"""The plant process on a real hilsim bus (virtual clock): frames at DBC cycles with valid
E2E, truth on the side channel, commands applied, inverter ramp-down on command loss, exit at
duration_s with done = 1."""
from __future__ import annotations

import shutil
import tempfile
import threading

import pytest

from hil_sim.core.config import convert
from hil_sim.core.dbc import e2e_data_id, load_dbc
from hil_sim.core.e2e import E2eChecker
from hil_sim.core.tx import TxLayer
from plant.setup import PlantSetup


@pytest.fixture
def sockdir(monkeypatch):
    d = tempfile.mkdtemp(prefix="hp", dir="/tmp")
    monkeypatch.setenv("HILSIM_SOCKET_DIR", d)
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _scenario(duration):
    return convert({"duration_s": duration, "driver": {"longitudinal": {"mode": "pedal", "points": [[0.0, 30.0]]}}},
                   PlantSetup, "test setup")


def _run(sockdir, duration, mcu_until_s=None):
    from hil_sim.core.clock import make_clock
    from hil_sim.bus.client import HilSimBus
    from hil_sim.bus.server import BusServer
    from plant.process import PlantProcess

    db = load_dbc()
    server = BusServer(channel="ptest", bitrate=500_000, clock="virtual", name_to_id={},
                       expect_participants=2 if mcu_until_s is not None else 1).start_thread()
    mon = HilSimBus("ptest", node="REC", monitor=True, lossless=True)
    result = {}

    def plant():
        bus = HilSimBus("ptest", node="PLANT", clocked=True)
        try:
            proc = PlantProcess(_scenario(duration), bus, make_clock("virtual", bus), db)
            result["rc"] = proc.run()
            result["proc"] = proc
        finally:
            bus.shutdown()

    th = threading.Thread(target=plant)
    th.start()
    if mcu_until_s is not None:                # a stand-in MCU pair: 50 N m on both axles, DBC cycle
        bus = HilSimBus("ptest", node="MCU", clocked=True)
        tx = TxLayer(db, bus, "MCU", check_sender=False)
        t = bus.clock_wait(0.0)
        while t < duration:
            if t < mcu_until_s:
                for name in ("MCU_F_InvCmd", "MCU_R_InvCmd"):
                    tx.send(name, {"InvMode": 1, "TracTorqueCmd": 50.0, "TvTorqueCmd": 0.0})
            t = bus.clock_wait(t + db.get_message_by_name("MCU_F_InvCmd").cycle_time / 1000.0)
        bus.shutdown()
    th.join(60)
    assert not th.is_alive()
    frames, truth = [], []
    while (m := mon.recv(0.2)) is not None:
        frames.append(m)
    while (rec := mon.recv_side(0.2)) is not None:
        if rec[0] == "/plant/truth":
            truth.append(rec[2])
    mon.shutdown()
    server.stop()
    return result, frames, truth, db


def test_plant_alone_sits_at_rest_and_sends_valid_frames(sockdir):
    result, frames, truth, db = _run(sockdir, 0.5)
    assert result["rc"] == 0
    by_name = {}
    for m in frames:
        msg = db.get_message_by_frame_id(m.arbitration_id)
        by_name.setdefault(msg.name, []).append(m)
    for name in ("IMU_Data", "SAS_Data", "ESC_WheelSpeeds_F", "ESC_WheelSpeeds_R", "APP_Pedal",
                 "INV_F_Fb", "INV_R_Fb"):
        ts = [m.timestamp for m in by_name[name]]
        assert len(ts) == 51, name                       # 0, 10, ..., 500 ms
        assert all(abs((b - a) - 0.010) < 1e-3 for a, b in zip(ts, ts[1:]))
        did = e2e_data_id(db.get_message_by_name(name))
        chk = E2eChecker(did, max_delta_counter=1)
        assert all(chk.check(bytearray(m.data)).data_usable for m in by_name[name]), name
    assert len(by_name["INV_F_Fb2"]) == 6                # 100 ms
    app = db.decode_message("APP_Pedal", bytes(by_name["APP_Pedal"][-1].data))
    assert app["PedalPosition"] == pytest.approx(30.0)
    inv = db.decode_message("INV_F_Fb", bytes(by_name["INV_F_Fb"][-1].data), decode_choices=False)
    assert inv["InvState"] == 0                          # Standby: no commands ever
    assert len(truth) == 51 and truth[-1]["done"] == 1 and truth[-2]["done"] == 0
    assert truth[-1]["t_s"] == pytest.approx(0.5)
    assert all(r["vx_m_s"] == 0.0 and r["x_m"] == 0.0 for r in truth)   # at rest, safely


def test_commands_drive_the_car_and_loss_ramps_down(sockdir):
    result, frames, truth, db = _run(sockdir, 0.8, mcu_until_s=0.4)
    assert result["rc"] == 0
    # commands reached the motors: torque 50 N m, the car moves
    at_03 = min(truth, key=lambda r: abs(r["t_s"] - 0.3))
    assert at_03["trac_torque_f_nm"] == pytest.approx(50.0, rel=0.02)
    assert at_03["vx_m_s"] > 0.1
    # after the commands stop (last at 0.395 s): RampDown + CmdTimeout, torque falls gradually
    fb = [(m.timestamp, db.decode_message("INV_F_Fb", bytes(m.data), decode_choices=False))
          for m in frames if m.arbitration_id == db.get_message_by_name("INV_F_Fb").frame_id]
    late = [v for t, v in fb if t > 0.45]
    assert late and all(v["InvState"] == 3 for v in late)
    fb2 = [db.decode_message("INV_F_Fb2", bytes(m.data), decode_choices=False)
           for m in frames if m.arbitration_id == db.get_message_by_name("INV_F_Fb2").frame_id
           and m.timestamp > 0.45]
    assert fb2 and all(v["FaultCode"] == 3 for v in fb2)
    torques = [r["trac_torque_cmd_f_nm"] for r in truth if r["t_s"] >= 0.39]
    steps = [a - b for a, b in zip(torques, torques[1:])]
    assert max(steps) <= 1000.0 * 0.010 + 1e-6          # ramp rate 1000 N m/s, never a step
    assert torques[-1] == pytest.approx(0.0, abs=1e-9)


def test_wall_clock_plant_reports_its_largest_wake_up_lateness():
    """On a wall clock the test drives, the wake-up at 0.10 s happens 45 ms late (the machine
    stalls the plant): the end's ``plant_stats`` event of node PLANT names that lateness and the
    plant time it woke at."""
    from hil_sim.core.clock import WallClock
    from plant.process import PlantProcess

    t = [0.0]

    class Bus:
        def __init__(self):
            self.side = []

        def set_filters(self, filters):
            pass

        def recv(self, timeout=None):
            if timeout:
                t[0] = round(t[0] + timeout + 1e-12, 9)     # to the deadline (on a 1 ns grid)
                if t[0] == 0.1:
                    t[0] = 0.145           # the stall
            return None

        def send(self, msg, timeout=None):
            pass

        def publish_side(self, topic, payload, t_s=None):
            self.side.append((topic, payload))

    bus = Bus()
    proc = PlantProcess(_scenario(0.3), bus, WallClock(monotonic=lambda: t[0], sleep=None), load_dbc())
    assert proc.run() == 0
    stats = [p for topic, p in bus.side if topic == "/events" and p.get("kind") == "plant_stats"]
    assert len(stats) == 1 and stats[0]["node"] == "PLANT" and stats[0]["run_start_s"] == 0.0
    step = stats[0]["tasks"]["step"]
    assert step["period_s"] == pytest.approx(0.01)
    assert step["late_max_s"] == pytest.approx(0.045, abs=1e-6)
    assert step["late_max_at_s"] == pytest.approx(0.145, abs=1e-6)
    assert step["late_wakeups"] >= 1
