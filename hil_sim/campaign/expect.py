"""What a fault run must show, from the fault reaction table, and the checks of it.

`expectation_for(spec)` takes the table's row of the fault class ``KIND:TARGET``
(`ecu.common.fault_reactions.match`), optionally overridden (a matrix's ``expect``);
`evaluate(run, ...)` gives the campaign's columns; the ``assert_*`` helpers raise
``AssertionError`` with a sentence a reviewer understands, e.g.
"expected U0100 at MCU_F within 30 ms of 2.000 s; first seen at 2.060 s".
Detection time = first ``dtc`` event of the expected code at the expected node at or after
the fault's start, minus the start (COORD.md, "fault reaction table").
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


# ------------------------------------------------------------------ checks on a run
def first_dtc(run, code: str, node: str, after_s: float):
    """Time of the first ``dtc`` event ``code`` at ``node`` at or after ``after_s`` (None: never)."""
    for e in run.dtc_events(code, node):
        t = float(e.get("t_s") or 0.0)
        if t >= after_s - 1e-9:
            return t
    return None


def first_value_time(run, signal: str, value, after_s: float):
    """First time at or after ``after_s`` that ``signal`` has ``value`` (a number or a DBC value
    name; None: never)."""
    t, v = run.signal(signal)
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
    dtcs = run.dtc_events()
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
    start = fault.start_s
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
                       for e in run.dtc_events()})
        msg = dtc_message(code, node, within_ms, after_s, t)
        if t is None and seen:
            msg += f" (DTCs stored: {', '.join(seen[:6])})"
        raise AssertionError(msg)
    return t


def assert_no_dtc(run, after_s: float = 0.0) -> None:
    evs = [e for e in run.dtc_events() if float(e.get("t_s") or 0.0) >= after_s]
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
    if exp.dtc:
        t_det = assert_dtc(run, exp.dtc, exp.dtc_node, exp.detect_within_ms, fault.start_s)
    ref = t_det if t_det is not None else fault.start_s
    for sig, value, within_ms in exp.reaction:
        assert_signal(run, sig, value, within_ms, ref, search_from_s=fault.start_s)
    assert_safe_state(run, exp.safe_state)
