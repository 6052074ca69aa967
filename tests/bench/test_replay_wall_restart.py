"""Process replay of a wall-clock recording with a restarted ECU (`hil_sim.replay_wall.ecu_lives`):
each life of the ECU is replayed apart, a new ECU on that life's own origin (its connection
after the restart), so its releases fall where its recorded ones did and its mode entries are
compared on its own clock. Where the lives cannot be told apart the replay says so, with the
recording time from which the compared frames and modes are another life's."""
import dataclasses
import math
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from hil_sim.core.dbc import load_dbc
from hil_sim.ecu_replay import print_result, replay_ecu
from hil_sim.recording import read_recording

ROOT = Path(__file__).resolve().parents[2]
LATE_S = 1.7            # the nodes came up this late into the synthetic wall recording
RESTARTS = {"VCU": 0.8, "MCU_R": 1.1}      # the new lives' clocks (the faults act on the tick before)
GRID_S = 0.02           # the ECUs' slowest task period


@pytest.fixture(scope="module")
def restarted(tmp_path_factory):
    """A virtual-clock run in which the VCU and the rear MCU were restarted."""
    out = tmp_path_factory.mktemp("restart") / "run"
    proc = subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--scenario", "launch-high-mu",
                           "--duration", "1.6", "--out", str(out), "--quiet", "--no-plots", "--in-process",
                           "--fault", f"restart:vcu@{RESTARTS['VCU'] - 0.001:.3f}",
                           "--fault", f"restart:mcu-rear@{RESTARTS['MCU_R'] - 0.001:.3f}",
                           "-c", "rs" + uuid.uuid4().hex[:8]], capture_output=True, text=True, cwd=ROOT,
                          timeout=240)
    assert proc.returncode in (0, 1), proc.stderr       # 1: the launch criteria under the restarts
    return read_recording(out / "recording.mcap", require_truth=False)


def _as_wall(rec):
    """``rec`` as a wall-clock bench records it: frames and bus events ``LATE_S`` later, each
    life's own events on the clock that life made when it connected (its 0 at its connection).
    A virtual-clock ECU releases its tasks on the bus's grid: its connection is put on the grid
    point its releases keep (the next 20 ms), as a wall-clock ECU's releases keep its own 0."""
    zero: dict[str, float] = {}
    events = []
    for e in rec.events:
        if e.get("source") == "bus":
            if e.get("kind") == "client_connected":
                zero[e["node"]] = math.ceil(round(e["t_s"] / GRID_S, 6)) * GRID_S
                e = {**e, "t_s": zero[e["node"]]}
            e = {**e, "t_s": e["t_s"] + LATE_S}
        elif e.get("node") in zero:
            e = {**e, "t_s": e["t_s"] - zero[e["node"]]}
        events.append(e)
    return dataclasses.replace(rec, frames=dataclasses.replace(rec.frames, t_s=rec.frames.t_s + LATE_S),
                               events=events, meta={**rec.meta, "clock": "wall", "faults": []})


def _rounded(entries):
    return [(round(t, 9), mode, reasons) for t, mode, reasons in entries]


@pytest.mark.parametrize("ecu,node", [("vcu", "VCU"), ("mcu-rear", "MCU_R")])
def test_each_life_of_a_restarted_ecu_is_replayed_on_its_own_origin(restarted, ecu, node, capsys):
    """Before: one ECU on the first life's origin through the restart (its state and counters
    ran on, the second life's mode entries sat on another clock): outputs differed from the
    restart on. Now both lives' outputs are as recorded and every mode entry matches."""
    res = replay_ecu(_as_wall(restarted), ecu, load_dbc())
    assert [life.index for life, _o in res.lives] == [0, 1]
    zeros = [o.zero_s for _life, o in res.lives]
    assert zeros == pytest.approx([LATE_S, LATE_S + RESTARTS[node]], abs=1e-9)
    assert all("connected to the bus" in o.how for _life, o in res.lives)
    assert res.identical, [(d.name, d.identical, d.compared, d.missing, d.extra, d.first_detail)
                           for d in res.diffs]
    assert sum(d.compared for d in res.diffs) > 200
    assert res.modes.unmatched == [] and res.ok
    assert _rounded(res.modes.replayed) == _rounded(res.modes.recorded)
    second = [e for e in res.lives[1][0].events if e.get("kind") == "mode"]
    assert second                                   # the second life's own mode entries are compared
    print_result(res)
    out = capsys.readouterr().out
    assert f"{ecu} lived 2 times (restarted); each life replayed apart" in out
    assert f"its 0 at recording time {LATE_S + RESTARTS[node]:.6f} s" in out
    assert "replay consistent with the wall-clock recording" in out


def test_lives_that_cannot_be_told_apart_are_said_so(restarted, capsys):
    """The second life's process_start missing: one life on the first origin, and the replay
    says from which recording time the frames and modes are another life's."""
    wall = _as_wall(restarted)
    starts = [i for i, e in enumerate(wall.events) if e.get("node") == "VCU" and e.get("kind") == "process_start"]
    assert len(starts) == 2
    res = replay_ecu(dataclasses.replace(wall, events=[e for i, e in enumerate(wall.events) if i != starts[1]]),
                     "vcu", load_dbc())
    assert len(res.lives) == 1
    assert "not told apart" in res.note and f"{LATE_S + RESTARTS['VCU']:.3f} s on" in res.note
    print_result(res)
    assert "NOTE: VCU connected 2 times" in capsys.readouterr().out


@pytest.fixture(scope="module")
def wall_restart(tmp_path_factory):
    """A short wall-clock run whose VCU is restarted: (run folder, recording)."""
    out = tmp_path_factory.mktemp("wallrestart") / "wall"
    proc = subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--clock", "wall", "--scenario",
                           "launch-high-mu", "--duration", "3", "--fault", "restart:vcu@1.5", "--out", str(out),
                           "--quiet", "--no-plots", "-c", "rw" + uuid.uuid4().hex[:8]],
                          capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert proc.returncode in (0, 1), proc.stderr
    return out, read_recording(out / "recording.mcap", require_truth=False)


def test_a_wall_run_with_a_restart_replays_each_life_from_its_connection(wall_restart):
    """A short wall-clock run whose VCU is restarted: the replay finds both lives and puts each
    one's clock at its own connection (within a task cycle: a loaded machine can make the clock
    late, the frames' phase then decides), and says so."""
    out, rec = wall_restart
    connects = [e["t_s"] for e in rec.events if e.get("source") == "bus" and e.get("kind") == "client_connected"
                and e.get("node") == "VCU"]
    assert len(connects) == 2
    res = replay_ecu(rec, "vcu", load_dbc())
    assert len(res.lives) == 2 and not res.note
    for (life, origin), t_connect in zip(res.lives, connects):
        assert abs(origin.zero_s - t_connect) < 0.02, (life.index, origin)
        assert life.frames_span[0] > t_connect
    assert res.lives[0][0].frames_span[1] < connects[1] < res.lives[1][0].frames_span[0]
    rep = subprocess.run([sys.executable, "-m", "hil_sim", "replay", "--ecu", "vcu", str(out / "recording.mcap")],
                         capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert rep.returncode in (0, 1), rep.stderr
    assert "vcu lived 2 times (restarted); each life replayed apart" in rep.stdout


def test_a_restarted_wall_ecu_stores_nothing_after_the_plant_and_replays_consistent(wall_restart):
    """The restarted VCU is a new process whose first vehicle frame comes after its restart; the
    bench gives it the run's start (``--run-start-monotonic``, hil_sim.bench.launch.Launch.restart_argv),
    so its run window (ecu.common.diagnostics.RunWindow) closes before the plant's last frame and
    the vehicle leaving stores no DTC. Before: its window counted ``--run-duration`` from its own
    first vehicle frame, ran past the plant's end, and it stored 7 U01xx codes and went to safe
    mode after the plant had stopped; its replay (the same window) entered safe mode there with
    the reasons in another order and exited 1 unless given ``--end``. Now the replay gives each
    life the window its recorded life had (its ``run_start``'s ``origin_s``) and exits 0."""
    out, rec = wall_restart
    assert "--run-start-monotonic" in (out / "logs" / "vcu.log").read_text()     # the restart's argv
    fr = rec.frames
    vehicle = [float(t) for t, s in zip(fr.t_s, fr.sender) if s not in ("VCU", "MCU_F", "MCU_R")]
    plant_end = max(vehicle)
    res = replay_ecu(rec, "vcu", load_dbc())
    assert len(res.lives) == 2
    life, origin = res.lives[1]
    starts = [e for e in life.events if e.get("kind") == "run_start"]
    ends = [e for e in life.events if e.get("kind") == "run_end"]
    assert len(starts) == 1 and isinstance(starts[0].get("origin_s"), float)
    assert len(ends) == 1 and origin.zero_s + ends[0]["end_s"] < plant_end     # recording time
    # the life's events are on its own clock: its 0 (within a task cycle) at its connection
    late = [(e["code"], round(origin.zero_s + e["t_s"], 3)) for e in life.events
            if e.get("kind") == "dtc" and e.get("active") and origin.zero_s + e["t_s"] > plant_end]
    assert late == [], f"DTCs stored after the plant's last frame at {plant_end:.3f} s"
    modes = [e for e in life.events if e.get("kind") == "mode" and origin.zero_s + e["t_s"] > plant_end]
    assert modes == []
    rep = subprocess.run([sys.executable, "-m", "hil_sim", "replay", "--ecu", "vcu", str(out / "recording.mcap")],
                         capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert rep.returncode == 0, rep.stdout[-2000:] + rep.stderr
    assert "replay consistent with the wall-clock recording" in rep.stdout


def test_a_restart_on_the_wall_clock_is_given_the_runs_start():
    """What a restart adds to a node's argv (both bench modes): on the wall clock, an ECU, once the
    run began, the run's start on CLOCK_MONOTONIC, which the new process puts on its own clock;
    nothing for the plant, before the start gate opened, or on the virtual clock (traces unchanged)."""
    from types import SimpleNamespace

    from hil_sim.bench.launch import Launch
    from hil_sim.core.clock import WallClock

    def launch(clock, origin):
        return SimpleNamespace(cfg=SimpleNamespace(clock=clock), t_run_origin=origin)

    assert Launch.restart_argv(launch("wall", 1234.5), "vcu") == ["--run-start-monotonic", "1234.5"]
    assert Launch.restart_argv(launch("wall", 1234.5), "mcu-rear") == ["--run-start-monotonic", "1234.5"]
    assert Launch.restart_argv(launch("wall", 1234.5), "plant") == []
    assert Launch.restart_argv(launch("wall", None), "vcu") == []
    assert Launch.restart_argv(launch("virtual", 1234.5), "vcu") == []
    clock = WallClock(monotonic=lambda: 1235.1, epoch=lambda: 0.0)      # made 0.6 s after the run began
    assert clock.at_monotonic(1234.5) == pytest.approx(-0.6)


def test_an_ecu_reset_in_a_life_is_not_another_life():
    """A UDS ECUReset emits a ``process_start`` with ``ecu_resets`` in the same process (same
    connection and clock): a restarted VCU that also got an ECUReset lived twice, not three
    times (before: the starts and connections disagreed and it fell back to one life, a NOTE)."""
    from types import SimpleNamespace

    from hil_sim.replay_wall import ecu_lives

    def bus(kind, t, client):
        return {"source": "bus", "kind": kind, "t_s": t, "node": "VCU", "client": client}

    def own(kind, t, **kw):
        return {"node": "VCU", "kind": kind, "t_s": t, **kw}

    events = [bus("client_connected", 1.0, 1), own("process_start", 0.0, clock="wall"), own("mode", 0.1),
              own("process_start", 0.3, clock="wall", ecu_resets=1), own("mode", 0.35),
              bus("client_dropped", 2.0, 1), bus("client_connected", 2.1, 2), own("process_start", 0.0, clock="wall")]
    frames = {0x100: [1.01, 1.5, 2.11, 2.5]}
    lives = ecu_lives(SimpleNamespace(events=events), "VCU", frames)
    assert [(life.index, life.start_s, life.end_s, life.note) for life in lives] == \
        [(0, -math.inf, 2.0, ""), (1, 2.1, math.inf, "")]
    assert [e.get("ecu_resets", 0) for e in lives[0].events if e["kind"] == "process_start"] == [0, 1]
    assert lives[0].own == {0x100: [1.01, 1.5]} and lives[1].own == {0x100: [2.11, 2.5]}
