"""Whether a run kept real time: the summary's ``realtime`` block from constructed
``task_stats`` events (hil_sim/bench/realtime.py), the rule's data file, the console rows."""
from __future__ import annotations

import pytest

from hil_sim.bench.realtime import RealtimeRule, load_rule, realtime_block
from hil_sim.report_console import print_summary, realtime_text, result_text

RULE = RealtimeRule(max_lateness_periods=2.0)


def _stats(node, **late):
    """A ``task_stats`` event of ``node``: per task (10 ms) its largest lateness and when [s]."""
    return {"kind": "task_stats", "node": node, "clock": "wall",
            "tasks": {name: {"period_s": 0.01, "runs": 500, "late_max_s": lm, "late_max_at_s": at}
                      for name, (lm, at) in late.items()}}


def test_a_stall_beyond_the_bound_loses_real_time_and_names_the_task():
    events = [{"kind": "run_start", "node": "VCU", "t_s": 1.9, "start_s": 1.5},
              _stats("VCU", control=(0.132, 4.71), diag=(0.004, 2.0)),
              _stats("MCU_F", control=(0.015, 3.0))]
    rt = realtime_block("wall", events, RULE)
    assert rt["kept"] is False
    assert rt["worst"] == {"node": "VCU", "task": "control", "lateness_ms": 132.0, "period_ms": 10.0,
                           "bound_ms": 20.0, "t_s": 3.21, "ecu_t_s": 4.71, "stalled_tasks": ["control"]}
    assert rt["max_lateness_periods"] == 2.0
    assert realtime_text(rt) == "LOST: VCU.control started 132 ms late at t = 3.21 s"


def test_a_stall_of_the_whole_process_names_the_node_and_every_task_it_hit():
    """A stalled ECU delays all its tasks; the one it runs last (uds) is the latest. The row
    names the node's stall and its tasks, not the last task alone; a task late at another
    time, or within its bound, is not part of it."""
    events = [{"kind": "run_start", "node": "VCU", "start_s": 1.5},
              _stats("VCU", control=(0.218, 8.10), tx=(0.221, 8.103), uds=(0.224, 8.106),
                     diag=(0.004, 2.0), bg=(0.030, 5.0))]
    rt = realtime_block("wall", events, RULE)
    assert rt["kept"] is False
    assert (rt["worst"]["task"], rt["worst"]["stalled_tasks"]) == ("uds", ["control", "tx", "uds"])
    assert realtime_text(rt) == "LOST: VCU stalled: control, tx, uds started up to 224 ms late at t = 6.61 s"


def test_the_plants_stall_is_on_the_runs_time():
    plant = {"kind": "plant_stats", "node": "PLANT", "clock": "wall", "run_start_s": 0.0,
             "tasks": {"step": {"period_s": 0.01, "runs": 500, "late_max_s": 0.041, "late_max_at_s": 2.5}}}
    rt = realtime_block("wall", [_stats("VCU", control=(0.003, 1.0)), plant], RULE)
    assert rt["kept"] is False and (rt["worst"]["node"], rt["worst"]["t_s"]) == ("PLANT", 2.5)
    assert realtime_text(rt) == "LOST: PLANT.step started 41 ms late at t = 2.50 s"


def test_within_the_bound_real_time_is_kept():
    events = [_stats("VCU", control=(0.019, 1.0)), _stats("MCU_R", control=(0.002, 2.0))]
    rt = realtime_block("wall", events, RULE)
    assert rt["kept"] is True and rt["worst"]["node"] == "VCU" and rt["worst"]["lateness_ms"] == 19.0
    assert rt["worst"]["t_s"] is None               # no run_start of the VCU: its own clock only
    assert realtime_text(rt) == "kept"


def test_without_a_run_start_the_ecus_clock_is_named():
    rt = realtime_block("wall", [_stats("MCU_R", control=(0.05, 7.25))], RULE)
    assert realtime_text(rt) == "LOST: MCU_R.control started 50 ms late at ECU time 7.25 s"


def test_virtual_clock_is_kept_by_construction():
    rt = realtime_block("virtual", [_stats("VCU", control=(None, None))], RULE)
    assert rt["kept"] is True and "by construction" in rt["why"]
    assert realtime_text(rt) == "kept (virtual clock: by construction)"


def test_wall_clock_without_lateness_is_unknown_not_kept():
    rt = realtime_block("wall", [{"kind": "task_stats", "node": "VCU", "tasks": {"control": {"period_s": 0.01}}}],
                        RULE)
    assert rt["kept"] is None
    assert realtime_text(rt).startswith("unknown")


def test_the_shipped_rule_is_data():
    assert load_rule().max_lateness_periods == pytest.approx(2.0)


def test_result_row_says_real_time_lost_only_on_a_failed_wall_run():
    lost = {"kept": False, "worst": {"node": "VCU", "task": "control", "lateness_ms": 132.0, "t_s": 3.21}}
    assert result_text({"passed": False, "clock": "wall", "realtime": lost}) == "FAILED (real time lost)"
    assert result_text({"passed": True, "clock": "wall", "realtime": lost}) == "PASSED"
    assert result_text({"passed": False, "clock": "wall", "realtime": {"kept": True}}) == "FAILED"
    assert result_text({"passed": False, "clock": "virtual", "realtime": {"kept": True}}) == "FAILED"


def test_console_prints_the_real_time_row(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    events = [{"kind": "run_start", "node": "VCU", "start_s": 1.5}, _stats("VCU", control=(0.132, 4.71))]
    summary = {"scenario": "launch-low-mu", "controller": "wosa", "clock": "wall", "passed": False,
               "completed": True, "criteria": [], "realtime": realtime_block("wall", events, RULE)}
    print_summary(summary)
    out = capsys.readouterr().out
    assert "real time" in out and "LOST: VCU.control started 132 ms late at t = 3.21 s" in out
    assert "FAILED (real time lost)" in out


def test_console_prints_completed_once_also_when_it_is_a_criterion(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    crit = {"criterion": "completed", "metric": "completed", "op": "==", "limit": True, "value": True,
            "ok": True, "reason": "ok"}
    for criteria, rows in (([crit], 1), ([], 1)):
        print_summary({"scenario": "launch-low-mu", "controller": "wosa", "clock": "virtual", "passed": True,
                       "completed": True, "criteria": criteria})
        out = capsys.readouterr().out
        assert sum(1 for line in out.splitlines() if line.strip("│┃ ").startswith("completed")) == rows, out


def test_task_timing_carries_the_largest_lateness():
    from hil_sim.bench.summary import task_timing

    timing = task_timing([_stats("VCU", control=(0.132, 4.71))])
    assert timing["VCU.control"]["late_max_ms"] == 132.0
