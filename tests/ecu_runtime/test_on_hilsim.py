"""The same runtime on the project's hilsim bus (in-process server, virtual clock): two
clocked runtimes, E2E frames, exact virtual timestamps."""
from __future__ import annotations

import threading

import can
import pytest

from hil_sim.core.clock import make_clock
from ecu.common.runtime import Runtime

from hil_sim.bus import server as server_mod


@pytest.fixture
def hilsim(tmp_path):
    path = tmp_path / "ecu-rt.sock"
    srv = server_mod.BusServer("ecu-rt", 500_000, "virtual", None, str(path),
                               expect_participants=2).start_thread()
    yield str(path)
    srv.stop()


def test_two_clocked_runtimes(db, hilsim):
    buses = {n: can.Bus(interface="hilsim", channel="ecu-rt", socket_path=hilsim, node=n,
                        clocked=True) for n in ("APP", "VCU")}
    try:
        app = Runtime("APP", buses["APP"], make_clock("virtual", buses["APP"]), db)
        vcu = Runtime("VCU", buses["VCU"], make_clock("virtual", buses["VCU"]), db)
        app.every(0.010, lambda t: app.tx.send("APP_Pedal", {"PedalPosition": 12.5}), name="tx")
        (pedal,) = vcu.rx.supervise(["APP_Pedal"])
        seen = []
        vcu.every(0.010, lambda t: seen.append((t, pedal.valid, pedal.age_s)), name="ctl")
        th = threading.Thread(target=app.run, kwargs={"until_s": 0.2}, daemon=True)
        th.start()
        assert vcu.run(until_s=0.2) == "until"
        th.join(10.0)
    finally:
        for b in buses.values():
            b.shutdown()
    assert len(seen) == 21
    assert all(abs(t - 0.01 * k) < 1e-9 for k, (t, _, _) in enumerate(seen))   # virtual time
    assert all(v for _, v, _ in seen[2:])
    assert all(0.0 <= age < 0.010 for _, _, age in seen[2:])   # stamped at delivery, < 1 cycle
    assert pedal.signals["PedalPosition"] == pytest.approx(12.5)
    assert pedal.errors == {"crc": 0, "dlc": 0, "sequence": 0, "repeated": 0, "late": 0}
    assert pedal.rx_count >= 19
