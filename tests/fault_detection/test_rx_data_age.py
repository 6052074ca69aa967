"""RX data age: a delayed message is a stale one (ecu/common/rx.py, max_latency_cycles)."""
import can

from ecu.common.rx import OK, TIMEOUT, RxLayer
from hil_sim.core.dbc import load_dbc
from hil_sim.core.tx import TxLayer

DB = load_dbc()


class _Sink:
    def __init__(self):
        self.frames = []

    def send(self, msg, timeout=None):
        self.frames.append(msg)


def _stream(n, delay_from=None, delay_s=0.0, jitter=()):
    """ESC_WheelSpeeds_F every 10 ms from the ESC; from frame ``delay_from`` on each frame is
    delivered ``delay_s`` late (a medium delay fault); ``jitter``: extra per-frame latency."""
    sink = _Sink()
    tx = TxLayer(DB, sink, "ESC", check_sender=False)
    tx.declare(["ESC_WheelSpeeds_F"])
    out = []
    for k in range(n):
        tx.send("ESC_WheelSpeeds_F", {"EscStatus": 0, "WheelSpeedL": 10.0, "WheelSpeedR": 10.0})
        late = (delay_s if delay_from is not None and k >= delay_from else 0.0) + (jitter[k % len(jitter)] if jitter else 0.0)
        out.append((0.01 * k + 0.0002 + late, sink.frames[-1]))
    return sorted(out, key=lambda x: x[0])


def _run(frames, t_end):
    rx = RxLayer(DB, error_debounce=1, max_latency_cycles=1.5)
    (rm,) = rx.supervise(["ESC_WheelSpeeds_F"])
    statuses = []
    i = 0
    for k in range(1, int(t_end / 0.01) + 1):
        t = 0.01 * k
        while i < len(frames) and frames[i][0] <= t:
            rx.on_frame(frames[i][1], frames[i][0])
            i += 1
        rx.update(t)
        statuses.append((round(t, 3), rm.status))
    return statuses


def test_a_delayed_message_stays_stale_while_the_delay_lasts():
    st = _run(_stream(200, delay_from=100, delay_s=0.030), 1.9)
    before = [s for t, s in st if t < 1.0]
    during = [s for t, s in st if 1.05 <= t]
    assert set(before[5:]) == {OK}
    assert set(during) == {TIMEOUT}, during            # never accepted again (was: flagged 20 ms)
    first = next(t for t, s in st if t >= 1.0 and s != OK)
    assert first <= 1.04                               # within 3 cycles + the task


def test_on_time_frames_with_bus_jitter_are_accepted():
    st = _run(_stream(200, jitter=(0.0, 0.004, 0.001, 0.008)), 1.9)
    assert {s for t, s in st if t > 0.05} == {OK}


def test_a_short_delay_is_tolerated():
    st = _run(_stream(200, delay_from=100, delay_s=0.010), 1.9)
    assert {s for t, s in st if t > 0.05} == {OK}
