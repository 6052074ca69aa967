"""TX/RX interaction layer over python-can's `virtual` interface, RX supervision on a fake clock."""
from __future__ import annotations

import math
import time

import can
import pytest
from e2e.p01 import e2e_p01_check

from ecu.common.rx import RxLayer
from hil_sim.core.tx import TxLayer

from .conftest import drain

IMU = {"ImuStatus": 0, "Ax": 1.234, "Ay": -4.5, "YawRate": 0.3141}


def _imu_frame(tx, **over):
    """Encode one IMU_Data payload as a can.Message (without sending)."""
    data = tx.encode("IMU_Data", {**IMU, **over})
    return can.Message(arbitration_id=128, is_extended_id=False, data=data)


def test_round_trip_with_counters_and_crc(db, bus_pair):
    a, b = bus_pair
    tx = TxLayer(db, a, "IMU")
    rx = RxLayer(db)
    (imu,) = rx.supervise(["IMU_Data"])
    counters = []
    for k in range(20):
        tx.send("IMU_Data", IMU)
        msg = b.recv(timeout=1.0)
        assert e2e_p01_check(bytearray(msg.data), 128)     # a standard P01 checker agrees
        counters.append(msg.data[1] & 0x0F)
        rx.on_frame(msg, k * 0.01)
    assert counters == list(range(15)) + list(range(5))
    assert imu.valid and imu.status == "ok" and imu.rx_count == 20
    assert imu.signals["Ax"] == pytest.approx(1.234, abs=0.0005)
    assert imu.signals["Ay"] == pytest.approx(-4.5, abs=0.0005)
    assert imu.signals["YawRate"] == pytest.approx(0.3141, abs=0.00005)
    assert imu.errors == {"crc": 0, "dlc": 0, "sequence": 0, "repeated": 0, "late": 0}
    assert tx.counts() == {"IMU_Data": 20}


def test_missing_signals_take_start_values_and_saturation(db, bus_pair):
    a, b = bus_pair
    tx = TxLayer(db, a, "VCU")
    rx = RxLayer(db)
    rx.supervise(["VCU_Long", "VCU_AxleReq_F"])
    tx.send("VCU_Long", {"FxTarget": 1200.0})
    tx.send("VCU_AxleReq_F", {"TracForceTarget": 99999.0, "TvForceTarget": math.nan,
                              "TvEnable": True})
    assert drain(b, rx, 0.0) == 2
    long_ = rx.get("VCU_Long").signals
    assert long_["FxTarget"] == 1200
    assert long_["FrontShare"] == pytest.approx(0.5)          # GenSigStartValue 100 x 0.005
    assert long_["FxAdjFactorF"] == pytest.approx(1.0)
    assert long_["SlipAdjFactorR"] == pytest.approx(1.0)
    req = rx.get("VCU_AxleReq_F").signals
    assert req["TracForceTarget"] == 16000                     # clamped to the DBC maximum
    assert req["TvForceTarget"] == 0 and req["TvEnable"] == 1
    assert tx.saturations == 1 and tx.invalid_values == 1
    assert tx.saturated == {"VCU_AxleReq_F.TracForceTarget": 1, "VCU_AxleReq_F.TvForceTarget": 1}


def test_send_errors_counted_then_bus_lost(db):
    from hil_sim.core.clock import BusLostError

    class FlakyBus:
        def __init__(self):
            self.fail = 0

        def send(self, msg):
            if self.fail:
                self.fail -= 1
                raise can.CanOperationError("No buffer space available")

    bus = FlakyBus()
    tx = TxLayer(db, bus, "VCU", max_send_errors=3)
    bus.fail = 2
    tx.send("VCU_Long")
    tx.send("VCU_Long")
    tx.send("VCU_Long")                       # transient errors: counted, not raised
    assert tx.send_errors == 2 and tx.counts() == {"VCU_Long": 1}
    bus.fail = 3
    with pytest.raises(BusLostError, match="cannot send VCU_Long"):
        for _ in range(3):
            tx.send("VCU_Long")


def test_tx_rejects_unknown_signal_and_foreign_message(db, bus_pair):
    tx = TxLayer(db, bus_pair[0], "VCU")
    with pytest.raises(KeyError, match="unknown signal"):
        tx.send("VCU_Long", {"NoSuchSignal": 1})
    with pytest.raises(ValueError, match="not a DBC sender"):
        tx.send("IMU_Data", IMU)
    with pytest.raises(KeyError, match="not in the DBC"):
        tx.declare(["Nope"])
    TxLayer(db, bus_pair[0], "plant").encode("IMU_Data", IMU)   # non-DBC node: plant may send


def test_status_counter_filled_and_checked(db):
    tx = TxLayer(db, None, "VCU")
    rx = RxLayer(db)
    (st,) = rx.supervise(["VCU_Status"])
    seen = []
    for k in range(18):
        data = tx.encode("VCU_Status", {"VcuMode": 1})
        seen.append(data[1] >> 4)
        rx.on_frame(can.Message(arbitration_id=512, is_extended_id=False, data=data), k * 0.02)
    assert seen == list(range(16)) + [0, 1]
    assert st.valid and st.errors["sequence"] == 0
    rx.on_frame(can.Message(arbitration_id=512, is_extended_id=False, data=data), 0.5)
    rx.on_frame(can.Message(arbitration_id=512, is_extended_id=False, data=data), 0.52)
    assert st.status == "repeated" and st.errors["repeated"] == 2


def test_timeout_after_k_cycles(db):
    tx = TxLayer(db, None, "IMU")
    events = []
    rx = RxLayer(db, timeout_factor=3, on_change=lambda m, old, t: events.append((old, m.status, t)))
    (imu,) = rx.supervise(["IMU_Data"])
    assert imu.timeout_s == pytest.approx(0.030)
    assert imu.status == "never" and not imu.valid
    for k in range(5):
        t = k * 0.01
        rx.on_frame(_imu_frame(tx), t)
        rx.update(t)
    assert imu.valid
    last = 0.04
    for t in (0.05, 0.06, 0.07):             # 3 cycles without a frame: still within timeout
        rx.update(t)
        assert imu.valid, t
        _imu_frame(tx)                       # the sender goes on; these frames are lost
    assert imu.age_s == pytest.approx(0.03)
    rx.update(0.071)
    assert not imu.valid and imu.status == "timeout"
    assert imu.age_s == pytest.approx(0.071 - last)
    assert imu.signals["Ax"] == pytest.approx(1.234, abs=1e-3)   # last good value kept
    # recovery: after a timeout the counter jump of the first frame resynchronises (no
    # sequence error), then two good frames (recover_debounce) make it valid
    for t in (0.10, 0.11, 0.12):
        rx.on_frame(_imu_frame(tx), t)
    assert imu.valid and imu.status == "ok" and imu.errors["sequence"] == 0
    assert events == [("never", "ok", 0.0), ("ok", "timeout", 0.071), ("timeout", "ok", 0.11)]


def test_sequence_errors_debounced(db):
    tx = TxLayer(db, None, "IMU")
    rx = RxLayer(db, error_debounce=2, recover_debounce=2, max_delta_counter=2)
    (imu,) = rx.supervise(["IMU_Data"])
    frames = [_imu_frame(tx, Ax=0.1 * k) for k in range(15)]
    rx.on_frame(frames[0], 0.00)
    rx.on_frame(frames[2], 0.01)                 # one lost: OK_SOME_LOST, usable
    assert imu.valid and imu.lost_frames == 1
    rx.on_frame(frames[6], 0.02)                 # jump of 4 > 2: sequence error #1
    assert imu.valid and imu.errors["sequence"] == 1
    assert imu.signals["Ax"] == pytest.approx(0.2, abs=1e-3)  # data of the bad frame not used
    rx.on_frame(frames[10], 0.03)                # sequence error #2 -> invalid
    assert imu.status == "sequence" and not imu.valid
    rx.on_frame(frames[11], 0.04)
    assert not imu.valid                         # one good frame is not enough
    rx.on_frame(frames[12], 0.05)
    assert imu.valid and imu.signals["Ax"] == pytest.approx(1.2, abs=1e-3)


def test_repeated_counter_and_bad_crc(db):
    tx = TxLayer(db, None, "IMU")
    rx = RxLayer(db, error_debounce=2)
    (imu,) = rx.supervise(["IMU_Data"])
    f0 = _imu_frame(tx)
    rx.on_frame(f0, 0.0)
    rx.on_frame(f0, 0.01)
    assert imu.valid and imu.errors["repeated"] == 1
    rx.on_frame(f0, 0.02)
    assert imu.status == "repeated"
    good = [_imu_frame(tx) for _ in range(4)]
    rx.on_frame(good[0], 0.03)
    rx.on_frame(good[1], 0.04)
    assert imu.valid
    bad = bytearray(good[2].data)
    bad[4] ^= 0x80                              # flip a payload bit: CRC no longer matches
    badmsg = can.Message(arbitration_id=128, is_extended_id=False, data=bad)
    rx.on_frame(badmsg, 0.05)
    assert imu.valid and imu.errors["crc"] == 1
    rx.on_frame(badmsg, 0.06)
    assert imu.status == "crc" and not imu.valid and rx.bad_frames == 2


def test_garbage_frames_never_raise(db):
    tx = TxLayer(db, None, "IMU")
    rx = RxLayer(db)
    (imu,) = rx.supervise(["IMU_Data"])
    rx.on_frame(_imu_frame(tx), 0.0)
    garbage = [
        can.Message(arbitration_id=128, is_extended_id=False, data=b"\x01\x02\x03"),   # short
        can.Message(arbitration_id=128, is_extended_id=False, data=bytes(12), is_fd=True),
        can.Message(arbitration_id=128, is_extended_id=False, is_remote_frame=True, dlc=8),
        can.Message(arbitration_id=128, is_extended_id=False, is_error_frame=True),
        can.Message(arbitration_id=128, is_extended_id=True, data=bytes(8)),   # other ID space
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)),
        can.Message(arbitration_id=128, is_extended_id=False, data=bytes(8)),  # zeros: bad CRC
    ]
    for k, g in enumerate(garbage):
        rx.on_frame(g, 0.001 * k)
    assert imu.errors["dlc"] == 4 and imu.errors["crc"] == 1
    assert rx.unknown_frames == 2 and rx.bad_frames == 5
    assert imu.status == "crc"
    assert imu.signals["Ax"] == pytest.approx(1.234, abs=1e-3)


def test_supervise_rejects_unknown(db):
    with pytest.raises(KeyError, match="not in the DBC"):
        RxLayer(db).supervise(["Nope"])
    with pytest.raises(KeyError, match="not supervised"):
        RxLayer(db).get("IMU_Data")


def test_per_frame_rx_cost(db):
    """Measured, reported, not asserted (shared machine): typical cost per RX frame."""
    tx = TxLayer(db, None, "plant")
    rx = RxLayer(db)
    names = ["IMU_Data", "SAS_Data", "APP_Pedal", "ESC_WheelSpeeds_F", "ESC_WheelSpeeds_R",
             "INV_F_Fb", "INV_R_Fb", "MCU_F_Status", "MCU_R_Status"]
    rx.supervise(names)
    msgs = []
    for _ in range(150):
        for n in names:
            m = db.get_message_by_name(n)
            msgs.append(can.Message(arbitration_id=m.frame_id, is_extended_id=False,
                                    data=tx.encode(n, {})))
    t0 = time.perf_counter()
    for k, m in enumerate(msgs):
        rx.on_frame(m, k * 1e-4)
    dt = (time.perf_counter() - t0) / len(msgs)
    print(f"\nRX cost per frame: {dt * 1e6:.1f} us over {len(msgs)} frames")
    assert all(rx.get(n).valid for n in names)
