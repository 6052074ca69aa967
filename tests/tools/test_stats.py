"""`hil-sim stats`: the bus-load library (hil_sim.bus.load) on synthetic frame
lists, and the command's monitor loop on a scripted bus."""
from __future__ import annotations

import io

import can
import pytest
from rich.console import Console

from hil_sim.bus import timing
from hil_sim.bus.load import Frame, StatsAccumulator, compute_stats, cycle_table, frame_bits, nominal_bus_load
from hil_sim.cli import main
from hil_sim.core.dbc import load_dbc
from tools.stats import load_bar, monitor

BITRATE = 500_000


@pytest.fixture(scope="module")
def nominal():
    return cycle_table(load_dbc())


def periodic(ident, period_s, n, t0=0.0, dlc=8, data=None, ext=False):
    payload = bytes(dlc) if data is None else data
    return [Frame(t=t0 + i * period_s, arbitration_id=ident, is_extended=ext, dlc=dlc, data=payload)
            for i in range(n)]


def row(report, ident, ext=False):
    return next(s for s in report.ids if s.key == (ident, ext))


def test_frame_bits_exact_and_worst_case():
    # classic bound incl. 3 IFS bits: 8n + g + 13 + floor((g + 8n - 1)/4)
    assert frame_bits(Frame(0, 0x123, dlc=8, data=bytes(8)), worst_case=True) == 135
    assert frame_bits(Frame(0, 0x123, dlc=0), worst_case=True) == 34 + 13 + 8
    assert frame_bits(Frame(0, 0x1F334455, is_extended=True, dlc=8, data=bytes(8)), worst_case=True) == 160
    assert frame_bits(Frame(0, 0x123, dlc=4, is_remote=True), worst_case=True) == 55    # no data field
    for ident, ext, data in ((0x123, False, bytes(8)), (0x555, False, b"\xAA" * 8), (0x000, False, b""),
                             (0x1F334455, True, b"\x11"), (0x7FF, False, b"\xff" * 8)):
        f = Frame(0, ident, is_extended=ext, dlc=len(data), data=data)
        exact, worst = frame_bits(f), frame_bits(f, worst_case=True)
        unstuffed = (54 if ext else 34) + 8 * len(data) + 13
        assert unstuffed <= exact <= worst
    # alternating bits need no stuffing at all: exact == unstuffed length
    assert frame_bits(Frame(0, 0x555, dlc=8, data=b"\x55" * 8)) < frame_bits(Frame(0, 0x000, dlc=8, data=bytes(8)))
    assert frame_bits(Frame(0, is_error=True)) == timing.ERROR_FRAME_BITS
    assert frame_bits(Frame(0, is_error=True), worst_case=True) == timing.ERROR_FRAME_WORST_BITS


def test_nominal_bus_load_of_the_dbc():
    load = nominal_bus_load(load_dbc(), BITRATE)
    # (2 x 115 + 135 + 3 x 115 + 95 + 4 x 135) x 100 + 5 x 135 x 50 + 2 x 135 x 10
    assert load.bits_per_s == pytest.approx(170_950)
    assert load.load == pytest.approx(0.3419)
    assert load.load_exact_zero < load.load


def test_periodic_message_on_time(nominal):
    frames = periodic(0x050, 0.010, 100, dlc=6)         # MCU_F_InvCmd, 10 ms
    rep = compute_stats(frames, BITRATE, nominal, t_start=0.0, t_end=1.0)
    s = row(rep, 0x050)
    assert (s.name, s.frames, s.cycle_ms, s.periods) == ("MCU_F_InvCmd", 100, 10, 99)
    assert s.rate_hz == pytest.approx(100.0)
    assert s.period_mean_ms == pytest.approx(10.0)
    assert s.period_std_ms == pytest.approx(0.0, abs=1e-6)
    assert s.err_max_ms == pytest.approx(0.0, abs=1e-6)
    assert s.flag == ""
    bits = frame_bits(frames[0])
    assert rep.bits_exact == 100 * bits
    assert rep.bits_worst == 100 * 115
    assert rep.load_exact == pytest.approx(100 * bits / BITRATE)
    assert rep.load_worst == pytest.approx(100 * 115 / BITRATE)
    assert rep.data_bytes == 100 * 6


def test_jitter_statistics_and_flags(nominal):
    # 10 ms message alternating 8 / 12 ms: mean 10, std 2, max error 2 -> fine (tolerance 50 %)
    t, frames = 0.0, []
    for i in range(101):
        frames.append(Frame(t, 0x080, dlc=8, data=bytes(8)))
        t += 0.008 if i % 2 == 0 else 0.012
    s = row(compute_stats(frames, BITRATE, nominal), 0x080)
    assert s.period_mean_ms == pytest.approx(10.0)
    assert s.period_std_ms == pytest.approx(2.0)
    assert s.err_max_ms == pytest.approx(2.0)
    assert s.err_mean_ms == pytest.approx(0.0, abs=1e-9)
    assert s.flag == ""
    # one gap of 16 ms (a late frame): JITTER, mean still within 10 %
    late = periodic(0x080, 0.010, 50) + periodic(0x080, 0.010, 50, t0=0.506)
    s = row(compute_stats(late, BITRATE, nominal), 0x080)
    assert s.flag == "JITTER" and s.err_max_ms == pytest.approx(6.0)
    # sent every 12 ms instead of 10: PERIOD
    s = row(compute_stats(periodic(0x080, 0.012, 50), BITRATE, nominal), 0x080)
    assert s.flag == "PERIOD" and s.err_mean_ms == pytest.approx(2.0)
    # every 20 ms: PERIOD and JITTER
    s = row(compute_stats(periodic(0x080, 0.020, 50), BITRATE, nominal), 0x080)
    assert s.flag == "PERIOD+JITTER"
    # tighter tolerances flag the alternating pattern
    s = row(compute_stats(frames, BITRATE, nominal, jitter_tolerance=0.1), 0x080)
    assert s.flag == "JITTER"


def test_missing_unknown_and_error_frames(nominal):
    frames = periodic(0x050, 0.005, 40, dlc=6) + periodic(0x7AB, 0.05, 4, dlc=2) + \
        [Frame(0.1, is_error=True)]
    rep = compute_stats(frames, BITRATE, nominal, t_start=0.0, t_end=0.199)
    assert row(rep, 0x7AB).flag == "not in DBC"
    assert row(rep, 0x051).flag == "MISSING"          # 5 ms cycle, 199 ms window
    assert row(rep, 0x200).flag == "MISSING"          # 20 ms
    assert all(s.key != (0x400, False) for s in rep.ids)   # 100 ms cycle: window too short to tell
    assert rep.error_frames == 1 and rep.frames == 45
    assert {s.key for s in rep.flagged} >= {(0x051, False), (0x200, False)}
    # without any DBC message on the bus nothing is reported missing
    rep = compute_stats(periodic(0x7AB, 0.05, 4, dlc=2), BITRATE, nominal, t_start=0.0, t_end=1.0)
    assert [s.flag for s in rep.ids] == ["not in DBC"]


def test_windows_carry_the_last_timestamp_over(nominal):
    frames = periodic(0x050, 0.005, 400, dlc=6)
    first = StatsAccumulator(BITRATE, nominal)
    for f in frames[:200]:
        first.add(f)
    second = StatsAccumulator(BITRATE, nominal, first.last_seen)
    for f in frames[200:]:
        second.add(f)
    s = row(second.report(1.0, 2.0), 0x050)
    assert s.periods == 200 and s.period_mean_ms == pytest.approx(5.0)


def test_an_explicit_window_counts_only_its_frames(nominal):
    frames = periodic(0x050, 0.010, 300, dlc=6)                      # 0 .. 2.99 s
    rep = compute_stats(frames, BITRATE, nominal, t_start=1.0, t_end=2.0)
    s = row(rep, 0x050)
    assert s.frames == 100 and s.rate_hz == pytest.approx(100.0)     # 1.00, 1.01, ..., 1.99
    assert rep.load_exact == pytest.approx(100 * frame_bits(frames[0]) / BITRATE)


def test_empty_input_and_bad_bitrate():
    rep = compute_stats([], BITRATE, {})
    assert rep.frames == 0 and rep.load_exact == 0.0 and rep.ids == []
    with pytest.raises(ValueError):
        StatsAccumulator(0)
    assert load_bar(0.5) == "|" + "X" * 10 + "." * 10 + "|"
    assert load_bar(1.7) == "|" + "X" * 20 + "|"


class ScriptedBus(can.BusABC):
    def __init__(self, frames):
        super().__init__(channel="scripted")
        self.frames = list(frames)

    def _recv_internal(self, timeout):
        if self.frames:
            return self.frames.pop(0), False
        return None, False

    def send(self, msg, timeout=None):
        raise can.CanOperationError("read only")


def test_monitor_reports_per_interval_in_bus_time(nominal):
    """Frames stamped in (virtual) bus time 0..3.5 s arrive in a burst: the
    windows follow the timestamps, not the wall clock."""
    msgs = []
    for i in range(700):                               # 5 ms, 3.5 s
        msgs.append(can.Message(arbitration_id=0x050, is_extended_id=False, data=bytes(6), timestamp=i * 0.005))
    buf = io.StringIO()
    console = Console(file=buf, width=160, color_system=None)
    bus = ScriptedBus(msgs)
    rc = monitor(bus, channel="eawd0", bitrate=BITRATE, interval=1.0, duration=3.0, nominal=nominal,
                 console=console)
    bus.shutdown()
    assert rc == 0
    text = buf.getvalue()
    heads = [line for line in text.splitlines() if line.startswith("eawd0@500000")]
    assert len(heads) == 4, text                       # 3 windows + summary
    assert heads[0].startswith("eawd0@500000  t 0.000..1.000 s  frames 200 ")
    assert "frames 200" in heads[1] and "frames 200" in heads[2]
    assert "summary of the run" in text and "frames 600" in heads[3]
    load = 200 * frame_bits(Frame(0, 0x050, dlc=6, data=bytes(6))) / BITRATE * 100
    assert f"load {load:.1f} % exact / {200 * 115 / BITRATE * 100:.1f} % worst case" in heads[0]
    assert "MCU_F_InvCmd" in text and "cyclic DBC messages not seen" in text


def test_stats_cli_bad_input(capsys):
    assert main(["stats", "-i", "virtual", "-c", "x", "--dbc", "/nonexistent.dbc"]) == 2
    assert capsys.readouterr().err.startswith("hil-sim stats: cannot load DBC")
    assert main(["stats", "-i", "no_such_interface", "-c", "x"]) == 2
    assert capsys.readouterr().err.startswith("hil-sim stats: cannot open bus")
    with pytest.raises(SystemExit) as info:
        main(["stats", "--interval", "0"])
    assert info.value.code == 2


def test_stats_cli_on_a_virtual_bus(channel, capsys):
    assert main(["stats", "-i", "virtual", "-c", channel, "--duration", "0.3", "--interval", "0.1"]) == 0
    out = capsys.readouterr().out
    assert out.count(f"{channel}@500000") >= 3


class SlowBus(ScriptedBus):
    """Hands out one frame per ``wall_gap`` seconds: a bench slower than real time."""

    def __init__(self, frames, wall_gap):
        super().__init__(frames)
        self.wall_gap = wall_gap

    def _recv_internal(self, timeout):
        import time
        time.sleep(min(self.wall_gap, timeout or 0))
        return super()._recv_internal(timeout)


def test_monitor_windows_follow_a_slow_virtual_clock(nominal):
    """0.5 ms of bus time per 2 ms of wall time: windows are cut on the frames'
    timestamps, so each 0.1 s window holds 0.1 s of bus traffic."""
    msgs = [can.Message(arbitration_id=0x7AB, is_extended_id=False, data=bytes(8), timestamp=i * 0.0005)
            for i in range(700)]
    buf = io.StringIO()
    bus = SlowBus(msgs, wall_gap=0.002)
    rc = monitor(bus, channel="v", bitrate=BITRATE, interval=0.1, duration=0.3, nominal=nominal,
                 console=Console(file=buf, width=160, color_system=None))
    bus.shutdown()
    assert rc == 0
    heads = [line for line in buf.getvalue().splitlines() if line.startswith("v@500000")]
    assert [h.split("frames ")[1].split()[0] for h in heads] == ["200", "200", "200", "600"]


def _log_file(tmp_path, period_s=0.010, n=300):
    path = tmp_path / "trace.log"
    with can.Logger(str(path)) as log:
        for i in range(n):
            log.on_message_received(can.Message(arbitration_id=0x050, data=bytes(6), is_extended_id=False,
                                                timestamp=100.0 + i * period_s, channel="vcan0"))
    return path


def test_stats_on_a_log_file_reports_one_window(tmp_path, capsys):
    path = _log_file(tmp_path)
    assert main(["stats", "--file", str(path), "--start", "101", "--end", "102"]) == 0
    out = capsys.readouterr().out
    bits = 100 * frame_bits(Frame(t=0.0, arbitration_id=0x050, dlc=6, data=bytes(6)))
    assert f"frames 100  bits {bits} exact" in out and "MCU_F_InvCmd" in out
    assert "MISSING" in out                                       # the other cyclic messages


@pytest.mark.parametrize("args, fragment", [
    (["--file", "/no/such.log"], "no such file"),
    (["--file", "{log}", "--start", "102", "--end", "101"], "must be after"),
    (["--start", "1"], "with --file only"),
])
def test_stats_file_bad_input_exits_2_with_one_line(tmp_path, capsys, args, fragment):
    log = _log_file(tmp_path, n=10)
    assert main(["stats", *[a.format(log=log) for a in args]]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and fragment in err[0]
