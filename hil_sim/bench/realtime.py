"""Did a run keep real time? The ``realtime`` block of ``summary.json``.

Virtual clock: every task runs at its release in simulated time, however slow the machine:
kept by construction. Wall clock: from each ECU task's largest start lateness within the run
(``late_max_s`` / ``late_max_at_s`` of the ``task_stats`` events, ecu/common/runtime.py; the
plant's wake-up loop reports its own in a ``plant_stats`` event, node PLANT, task ``step``:
plant/process.py)
against the rule of ``realtime.toml`` (next to this module): a task later than
``max_lateness_periods`` of its periods lost real time. The run's verdict does not change
(its criteria decide); this says whether the machine kept up.
"""
from __future__ import annotations

from pathlib import Path

from hil_sim.core.config import Config, Positive, load

RULE_PATH = Path(__file__).with_name("realtime.toml")
STATS_KINDS = ("task_stats", "plant_stats")     # the ECUs' events; the plant's (wall clock)


class RealtimeRule(Config):
    max_lateness_periods: Positive


def load_rule(path: Path = RULE_PATH) -> RealtimeRule:
    return load(path, RealtimeRule, "real-time rule")


def _run_starts(events) -> dict[str, float]:
    """Per node, its estimate of the run's start on its own clock (the ``run_start`` event
    of its RunWindow: the vehicle's first frame), the first one."""
    out: dict[str, float] = {}
    for e in events:
        if e.get("kind") == "run_start" and isinstance(e.get("start_s"), (int, float)):
            out.setdefault(str(e.get("node")), float(e["start_s"]))
    return out


def _stalled_with(tasks: dict, at_s, rule: RealtimeRule) -> list[str]:
    """The node's tasks, in its run order, that lost real time in the same stall as the one at
    ``at_s`` (their largest lateness beyond the bound and within one bound of ``at_s``): a
    stalled process delays all its tasks, and the one it runs last is the latest, so the
    worst task alone does not say which work the stall hit."""
    out = []
    for name, st in tasks.items():
        late, period, t = st.get("late_max_s"), st.get("period_s"), st.get("late_max_at_s")
        if not all(isinstance(v, (int, float)) for v in (late, period, t, at_s)) or period <= 0:
            continue
        bound = rule.max_lateness_periods * period
        if late > bound and abs(t - at_s) <= bound:
            out.append(name)
    return out


def realtime_block(clock: str, events, rule: RealtimeRule | None = None) -> dict:
    """The ``realtime`` block of a run on ``clock`` from its events.

    ``kept``: True / False, or None on the wall clock when no ECU reported its lateness
    (no ``task_stats`` event with ``late_max_s``). ``worst``: the task furthest beyond (or
    closest to) its bound: node, task, lateness [ms], period [ms], bound [ms], ``t_s`` (time
    from the run's start: the node's ``run_start`` event, or the stats' ``run_start_s``; None
    without either), ``ecu_t_s`` (the node's own clock) and ``stalled_tasks`` (`_stalled_with`:
    the node's tasks that lost real time in the same stall)."""
    rule = rule or load_rule()
    rule_d = {"max_lateness_periods": rule.max_lateness_periods,
              "rule": f"a task starting more than {rule.max_lateness_periods:g} of its periods "
                      f"after its release lost real time"}
    if clock != "wall":
        return {"clock": clock, "kept": True, **rule_d,
                "why": "virtual clock: every task runs at its release in simulated time, however "
                       "slow the machine (kept by construction)",
                "worst": None}
    starts = _run_starts(events)
    worst = None
    worst_ratio = -1.0
    for e in events:
        if e.get("kind") not in STATS_KINDS or not isinstance(e.get("tasks"), dict):
            continue
        node = str(e.get("node"))
        t0 = e.get("run_start_s")          # the plant's times are the run's: 0
        t0 = float(t0) if isinstance(t0, (int, float)) else starts.get(node)
        for name, st in e["tasks"].items():
            late, period = st.get("late_max_s"), st.get("period_s")
            if not isinstance(late, (int, float)) or not isinstance(period, (int, float)) or period <= 0:
                continue
            bound = rule.max_lateness_periods * period
            if late / bound > worst_ratio:
                at = st.get("late_max_at_s")
                worst_ratio = late / bound
                worst = {"node": node, "task": name, "lateness_ms": round(late * 1e3, 3),
                         "period_ms": round(period * 1e3, 3), "bound_ms": round(bound * 1e3, 3),
                         "t_s": round(at - t0, 3) if at is not None and t0 is not None else None,
                         "ecu_t_s": round(at, 3) if at is not None else None,
                         "stalled_tasks": _stalled_with(e["tasks"], at, rule)}
    if worst is None:
        return {"clock": clock, "kept": None, **rule_d,
                "why": "no ECU reported its tasks' start lateness", "worst": None}
    kept = worst_ratio <= 1.0
    return {"clock": clock, "kept": kept, **rule_d,
            "why": "every task started within its bound" if kept else
                   f"{worst['node']}.{worst['task']} started {worst['lateness_ms']:g} ms late "
                   f"(bound {worst['bound_ms']:g} ms)",
            "worst": worst}

