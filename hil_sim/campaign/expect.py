"""What a fault run must show, from the fault reaction table, and the checks of it.

`expectation_for(spec)` takes the table's row of the fault class ``KIND:TARGET``
(`ecu.common.fault_reactions.match`), optionally overridden (a matrix's ``expect``);
`evaluate(run, ...)` gives the campaign's columns; the ``assert_*`` helpers raise
``AssertionError`` with a sentence a reviewer understands, e.g.
"expected U0100 at MCU_F within 30 ms of 2.000 s; first seen at 2.060 s".
Detection time = first ``dtc`` event of the expected code at the expected node at or after
the fault's start, minus the start (COORD.md, "fault reaction table").

Every time these checks compare is on one time line per run, the vehicle's (`time_base`): the
fault's ``start_s``, an ``after_s``, the messages' seconds. On the virtual clock all of a run's
times already are (one bus time). On the wall clock an ECU's event ``t_s`` is on its own clock and
the signals on the recording's (bus) time line: both are converted at the edge (`TimeBase`), and a
fault counts from when it acted (its ``fault_activated`` / ``fault`` event).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

SAFE_STATES = ("beta_below_5deg", "stops_in_lane", "none")
BETA_SAFE_DEG = 5.0                  # issue 11: safe state |beta| < 5 deg
STOPPED_SPEED_M_S = 0.5              # "stops": |vx| below this at the end of the run
LANE_HALF_WIDTH_M = 1.75             # "in its lane": |lateral deviation| within half a 3.5 m lane
EXPECT_KEYS = ("dtc", "dtc_node", "detect_within_ms", "reaction", "safe_state")


class ExpectationError(ValueError):
    """A bad ``expect`` override (one line naming the key)."""


@dataclass(frozen=True)
class Expectation:
    dtc: str = ""                              # "" = no DTC expected
    dtc_node: str = ""
    detect_within_ms: float = 0.0
    reaction: tuple = ()                       # ((signal, value, within_ms), ...)
    safe_state: str = "none"
    source: str = "none"                       # reaction table row id, "expect", "baseline", "none"
    note: str = ""
    detectable_when: str = "always"
    extra: dict = field(default_factory=dict)


BASELINE = Expectation(source="baseline", safe_state="none")


def expectation_for(spec, override: dict | None = None, reactions=None) -> Expectation:
    """The expectation of fault ``spec`` (a `FaultSpec`): the reaction table's row, overridden by
    ``override`` (keys of `EXPECT_KEYS`); no row and no override -> nothing expected."""
    base = Expectation()
    try:
        from ecu.common.fault_reactions import match
    except ImportError:              # a tree without the reaction table
        match = None
    row = match(spec, reactions) if match is not None else None
    if row is not None:
        base = Expectation(row.dtc, row.dtc_node, row.detect_within_ms,
                           tuple((r.signal, r.value, r.within_ms) for r in row.reaction), row.safe_state,
                           row.id, row.note, getattr(row, "detectable_when", "always"))
    if not override:
        return base
    return apply_override(base, override)


def apply_override(base: Expectation, override: dict) -> Expectation:
    unknown = set(override) - set(EXPECT_KEYS)
    if unknown:
        raise ExpectationError(f"expect: unknown key {sorted(unknown)[0]!r}; expected {', '.join(EXPECT_KEYS)}")
    vals = {k: getattr(base, k) for k in EXPECT_KEYS}
    for k, v in override.items():
        if k in ("dtc", "dtc_node") and not isinstance(v, str):
            raise ExpectationError(f"expect.{k}: expected a string, got {v!r}")
        if k == "detect_within_ms" and (isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0):
            raise ExpectationError(f"expect.detect_within_ms: expected a number >= 0, got {v!r}")
        if k == "safe_state" and v not in SAFE_STATES:
            raise ExpectationError(f"expect.safe_state: expected one of {', '.join(SAFE_STATES)}, got {v!r}")
        if k == "reaction":
            try:
                v = tuple((str(r["signal"]), r["value"], float(r["within_ms"])) for r in v)
            except (TypeError, KeyError, ValueError):
                raise ExpectationError("expect.reaction: expected [{ signal = \"MSG.Signal\", value = ..., "
                                       "within_ms = N }, ...]") from None
        vals[k] = v
    if vals["dtc"] and vals["detect_within_ms"] <= 0:
        raise ExpectationError("expect.detect_within_ms: a DTC needs a limit > 0 ms")
    return Expectation(**vals, source="expect" if base.source == "none" else f"{base.source}+expect",
                       note=base.note, detectable_when=base.detectable_when)


def applies_to(exp: Expectation, scenario: dict | None) -> bool:
    """A plausibility row shows only when the manoeuvre's motion contradicts the sensor
    (``detectable_when``): "cornering" needs a steered path, the others a moving car."""
    if exp.detectable_when != "cornering" or not scenario:
        return True
    lat = ((scenario.get("driver") or {}).get("lateral") or {})
    return not (lat.get("mode") == "path" and lat.get("path") == "straight")


# ------------------------------------------------------------------ the run's time base
LIFE_BREAK_S = 1e-6     # an ECU's event clock going back (in arrival order): a new process (restart)


@dataclass(frozen=True)
class TimeBase:
    """The one time line of a run's checks: the vehicle's. ``identity`` (virtual clock, or a run
    without the wall clock's records): every time is taken as it is. Wall clock: ``origin_s`` is
    the vehicle's time 0 on the recording's (bus) time line (`hil_sim.recording.vehicle_origin_s`: the
    bus server's last ``fault_origin``, else the plant's truth stamps less ``plant_t_s``); ``dtcs`` the ``dtc`` events with ``t_s`` on
    the vehicle's line (the ECU's clock taken onto the bus line by the smallest log time less
    ``t_s`` of that node's events of the same process life, ``t_ecu_s`` the time as sent);
    ``acts``: (fault key, vehicle time it first acted) from the fault events (a process fault's act
    on the bus line, ``bus_t_s``, less ``origin_s``)."""

    identity: bool = True
    origin_s: float = 0.0
    dtcs: tuple = ()
    acts: tuple = ()

    def signal_s(self, t):
        """Times on the recording's line (signals, truth) -> the vehicle's."""
        return t if self.identity else np.asarray(t, float) - self.origin_s

    def fault_start_s(self, fault) -> float:
        """When ``fault`` acted, on the vehicle's line (its ``start_s`` when no event says)."""
        if not self.identity:
            want = _fault_key(fault)
            for key, t in self.acts:
                if key == want:
                    return t
        return fault.start_s


IDENTITY = TimeBase()


def _run_clock(run) -> str:
    rec = getattr(run, "rec", None)
    clock = (getattr(rec, "meta", None) or {}).get("clock") if rec is not None else None
    if clock is None:
        try:
            clock = (run.summary or {}).get("clock")
        except Exception:  # noqa: BLE001 - a run without a summary: its recording's word only
            clock = None
    return str(clock or "virtual")


def _fault_key(f) -> tuple | None:
    """(kind, target, start, end) of a fault spec (a `FaultSpec`, or a dict: its ``to_dict`` or the
    bus server's medium form), for finding the fault's events."""
    d = f if isinstance(f, dict) else {"kind": getattr(f, "kind", None), "target": getattr(f, "target", None),
                                       "start_s": getattr(f, "start_s", None), "end_s": getattr(f, "end_s", None)}
    try:
        kind, target = str(d["kind"]), d.get("target")
        start = round(float(d.get("start_s") or 0.0), 9)
        end = d.get("end_s")
        end = math.inf if end is None else round(float(end), 9)
    except (KeyError, TypeError, ValueError):
        return None
    if kind == "babble":
        target = None                            # the bus names its babbler "BABBLER"
    elif isinstance(target, str) and target.lower().startswith("0x"):
        try:
            target = int(target, 16)
        except ValueError:
            pass
    return kind, target, start, end


def time_base(run) -> TimeBase:
    """The run's `TimeBase` (computed once per run object)."""
    tb = getattr(run, "_expect_time_base", None)
    if tb is not None:
        return tb
    tb = _make_time_base(run)
    try:
        run._expect_time_base = tb
    except AttributeError:
        pass
    return tb


def _make_time_base(run) -> TimeBase:
    rec = getattr(run, "rec", None)
    if _run_clock(run) != "wall" or rec is None:
        return IDENTITY
    events = list(getattr(rec, "events", None) or [])
    logs = list(getattr(rec, "event_log_s", None) or [])
    if len(logs) != len(events):
        return IDENTITY                          # no log times: nothing to convert with
    from hil_sim.recording.origin import vehicle_origin_s

    origin = vehicle_origin_s(rec, wall=True)
    # an ECU's clock onto the bus line, per node and process life (a restart starts a new clock)
    by_node: dict = {}
    for e, lt in sorted(zip(events, logs), key=lambda x: x[1]):
        node = e.get("node")
        if node is None or e.get("source") == "bus" or not isinstance(e.get("t_s"), (int, float)):
            continue
        lives = by_node.setdefault(node, [])
        t = float(e["t_s"])
        if not lives or t < lives[-1]["last"] - LIFE_BREAK_S:
            lives.append({"last": t, "offset": lt - t, "events": []})
        life = lives[-1]
        life["last"] = t
        life["offset"] = min(life["offset"], lt - t)
        life["events"].append(e)
    dtcs = []
    for lives in by_node.values():
        for life in lives:
            for e in life["events"]:
                if e.get("kind") == "dtc":
                    t_ecu = float(e["t_s"])
                    dtcs.append({**e, "t_s": t_ecu + life["offset"] - origin, "t_ecu_s": t_ecu})
    dtcs.sort(key=lambda e: e["t_s"])
    acts: dict = {}
    for e, lt in zip(events, logs):
        kind = e.get("kind")
        if kind == "fault_activated":            # the bus server's: its t_s is on the bus line
            key, t = _fault_key(e.get("spec")), float(e.get("t_s", lt)) - origin
        elif kind == "fault" and e.get("phase") == "start":
            # the supervisor's process fault: its act on the bus line, onto the vehicle's by the same
            # zero as the bus's faults, DTCs and signals (its ``vehicle_t_s`` may count from another:
            # the start gate's opening before the server's first ``fault_origin``, an earlier estimate)
            if isinstance(e.get("bus_t_s"), (int, float)):
                t = float(e["bus_t_s"]) - origin
            elif isinstance(e.get("vehicle_t_s"), (int, float)):
                t = float(e["vehicle_t_s"])
            else:
                continue
            key = _fault_key(e.get("fault"))
        else:
            continue
        if key is not None and key not in acts:
            acts[key] = t
    return TimeBase(False, origin, tuple(dtcs), tuple(acts.items()))


def fault_start_s(run, fault) -> float:
    """When ``fault`` acted on the run's time line (`time_base`): its ``start_s`` on the virtual clock."""
    return time_base(run).fault_start_s(fault)


def run_dtc_events(run, code: str | None = None, node: str | None = None) -> list[dict]:
    """The run's ``dtc`` events with ``t_s`` on its time line (`time_base`), in time order."""
    tb = time_base(run)
    if tb.identity:
        return run.dtc_events(code, node) if (code, node) != (None, None) else run.dtc_events()
    return [e for e in tb.dtcs if (code is None or e.get("code") == code) and (node is None or e.get("node") == node)]


# ------------------------------------------------------------------ checks on a run
def first_dtc(run, code: str, node: str, after_s: float):
    """Time of the first ``dtc`` event ``code`` at ``node`` at or after ``after_s`` (None: never)."""
    for e in run_dtc_events(run, code, node):
        t = float(e.get("t_s") or 0.0)
        if t >= after_s - 1e-9:
            return t
    return None


def first_value_time(run, signal: str, value, after_s: float):
    """First time at or after ``after_s`` that ``signal`` has ``value`` (a number or a DBC value
    name; None: never)."""
    t, v = run.signal(signal)
    t = time_base(run).signal_s(t)
    want = run.signal_value(signal, value)
    hit = np.flatnonzero((t >= after_s - 1e-9) & np.isclose(v.astype(float), want, rtol=0.0, atol=1e-9))
    return float(t[hit[0]]) if hit.size else None


def safe_state_ok(run, state: str) -> tuple[bool, str]:
    """``(ok, why)`` of a safe-state criterion on the run's truth."""
    if state == "none":
        return True, "no safe state required"
    s = run.summary
    if state == "beta_below_5deg":
        b = s.get("max_abs_beta_deg")
        if b is None:
            t, beta = run.truth("beta_rad")
            b = math.degrees(float(np.max(np.abs(beta)))) if beta.size else 0.0
        return b < BETA_SAFE_DEG, f"max |beta| {b:.2f} deg (limit {BETA_SAFE_DEG:g} deg)"
    if state == "stops_in_lane":
        _, vx = run.truth("vx_m_s")
        dev = s.get("max_abs_lateral_deviation_m")
        stopped = bool(vx.size) and abs(float(vx[-1])) < STOPPED_SPEED_M_S
        in_lane = dev is None or dev <= LANE_HALF_WIDTH_M
        why = f"final speed {float(vx[-1]) if vx.size else float('nan'):.2f} m/s, max lateral deviation " + \
              (f"{dev:.2f} m" if dev is not None else "n/a")
        return stopped and in_lane, why
    raise ValueError(f"safe_state {state!r}; expected one of {', '.join(SAFE_STATES)}")


def evaluate(run, fault, exp: Expectation) -> dict:
    """The campaign's outcome columns of one finished run (``fault``: a `FaultSpec` or None)."""
    s = run.summary
    out = {"completed": bool(s.get("completed")), "max_abs_beta_deg": s.get("max_abs_beta_deg"),
           "max_abs_lateral_deviation_m": s.get("max_abs_lateral_deviation_m"),
           "detected": "", "detection_ms": "", "dtc": "", "within_limit": "", "reaction_ok": "",
           "safe_state": exp.safe_state, "safe_ok": "", "why": [],
           # the scenario's own [pass] criteria (summary.json "passed"): reported, not the campaign's
           # outcome, which is the fault expectation's (a faulted run may miss a lane-change target)
           "criteria_ok": bool(s.get("passed"))}
    dtcs = run_dtc_events(run)
    if fault is None:                        # baseline: a clean run stores no DTC and completes
        out["dtc"] = " ".join(sorted({f"{e.get('code')}@{e.get('node')}" for e in dtcs}))
        out["detected"] = bool(dtcs)
        ok = not dtcs and out["completed"]
        if dtcs:
            out["why"].append(f"clean run stored DTCs {out['dtc']}")
        if not out["completed"]:
            out["why"].append(f"not completed ({s.get('completed_reason') or s.get('failure') or '?'})")
        out["passed"] = ok
        return out
    start = fault_start_s(run, fault)
    out["dtc"] = exp.dtc
    ok = True
    t_det = None
    if exp.dtc:
        t_det = first_dtc(run, exp.dtc, exp.dtc_node, start)
        out["detected"] = t_det is not None
        if t_det is not None:
            ms = (t_det - start) * 1e3
            out["detection_ms"] = round(ms, 1)
            out["within_limit"] = ms <= exp.detect_within_ms + 1e-6
        else:
            out["within_limit"] = False
        if not out["within_limit"]:
            ok = False
            out["why"].append(dtc_message(exp.dtc, exp.dtc_node, exp.detect_within_ms, start, t_det))
    ref = t_det if t_det is not None else start + exp.detect_within_ms / 1e3
    r_ok = True
    for sig, value, within_ms in exp.reaction:
        try:
            t = first_value_time(run, sig, value, start)
        except KeyError as exc:
            t, r_ok = None, False
            out["why"].append(str(exc))
            continue
        if t is None or t > ref + within_ms / 1e3 + 1e-9:
            r_ok = False
            out["why"].append(reaction_message(sig, value, within_ms, ref, t))
    out["reaction_ok"] = r_ok if exp.reaction else ""
    ok = ok and r_ok
    try:
        safe, why = safe_state_ok(run, exp.safe_state)
    except KeyError as exc:
        safe, why = False, str(exc)
    out["safe_ok"] = safe
    if not safe:
        ok = False
        out["why"].append(f"safe state {exp.safe_state} not reached: {why}")
    out["passed"] = ok
    return out


# ------------------------------------------------------------------ assertion helpers
def dtc_message(code: str, node: str, within_ms: float, after_s: float, t_seen) -> str:
    head = f"expected {code} at {node} within {within_ms:g} ms of {after_s:.3f} s"
    return head + (f"; first seen at {t_seen:.3f} s" if t_seen is not None else "; never seen")


def reaction_message(signal: str, value, within_ms: float, ref_s: float, t_seen) -> str:
    head = f"expected {signal} = {value} within {within_ms:g} ms of {ref_s:.3f} s"
    return head + (f"; first at {t_seen:.3f} s" if t_seen is not None else "; never reached")


def assert_dtc(run, code: str, node: str, within_ms: float, after_s: float = 0.0) -> float:
    """The DTC ``code`` is stored at ``node`` within ``within_ms`` after ``after_s``; returns the
    detection time [s]."""
    t = first_dtc(run, code, node, after_s)
    if t is None or (t - after_s) * 1e3 > within_ms + 1e-6:
        seen = sorted({f"{e.get('code')}@{e.get('node')} ({float(e.get('t_s') or 0):.3f} s)"
                       for e in run_dtc_events(run)})
        msg = dtc_message(code, node, within_ms, after_s, t)
        if t is None and seen:
            msg += f" (DTCs stored: {', '.join(seen[:6])})"
        raise AssertionError(msg)
    return t


def assert_no_dtc(run, after_s: float = 0.0) -> None:
    evs = [e for e in run_dtc_events(run) if float(e.get("t_s") or 0.0) >= after_s]
    if evs:
        first = evs[0]
        raise AssertionError(f"expected no DTC after {after_s:.3f} s; {len(evs)} stored, the first "
                             f"{first.get('code')} at {first.get('node')} at {float(first.get('t_s') or 0):.3f} s")


def assert_signal(run, signal: str, value, within_ms: float, after_s: float, search_from_s: float | None = None) -> float:
    """``signal`` takes ``value`` within ``within_ms`` after ``after_s`` (looked for from
    ``search_from_s``, default ``after_s``: a reaction may come with the detection); returns the time."""
    t = first_value_time(run, signal, value, after_s if search_from_s is None else search_from_s)
    if t is None or t > after_s + within_ms / 1e3 + 1e-9:
        raise AssertionError(reaction_message(signal, value, within_ms, after_s, t))
    return t


def assert_safe_state(run, state: str) -> None:
    ok, why = safe_state_ok(run, state)
    if not ok:
        raise AssertionError(f"expected safe state {state}; {why}")


def assert_reaction(run, fault, exp: Expectation) -> None:
    """Everything the expectation asks: detection within the limit, the signal reactions, the safe state."""
    t_det = None
    start = fault_start_s(run, fault)
    if exp.dtc:
        t_det = assert_dtc(run, exp.dtc, exp.dtc_node, exp.detect_within_ms, start)
    ref = t_det if t_det is not None else start
    for sig, value, within_ms in exp.reaction:
        assert_signal(run, sig, value, within_ms, ref, search_from_s=start)
    assert_safe_state(run, exp.safe_state)
