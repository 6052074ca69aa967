"""Comparing an ECU's outputs with a recording's, frame by frame, without false differences.

Used by process replay (`hil_sim.ecu_replay`: replayed frames stamped with the
tick they were sent in) and by rest-bus simulation (`hil_sim.restbus`: frames
of a new recording, stamped with their delivery time).

Alignment is by message and time, not by position: a recorded frame of a
message pairs with the replayed frame of the same message nearest in time,
within half the message's cycle time (``GenMsgCycleTime``; 5 ms when it has
none). A replayed frame with no recorded partner is *missing* from the
recording, a recorded one with none is *extra*.

Medium faults of the recorded run (``fault_activated`` / ``fault_deactivated``
events, or the ``faults`` of ``/bench/meta``) changed what the recording holds:
frames of the messages a fault targets, inside its window (plus its delay), are
set aside (``under_fault``): a frame the bus dropped is missing in the recording
as it must be, a corrupted one differs from what the ECU sent. They are counted,
not called differences.

Signals the DBC declares wall-clock measurements (signal attribute
``WallClockMeasurement`` = 1, `hil_sim.core.dbc.wallclock_signals`) differ from
run to run by nature: they, and the E2E CRC that covers them, are left out of
the comparison unless ``include_wallclock``.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field

DEFAULT_TOLERANCE_S = 0.005      # pairing window of a message without a cycle time


@dataclass
class MessageDiff:
    name: str
    recorded: int = 0
    replayed: int = 0
    identical: int = 0
    compared: int = 0                 # pairs compared (outside fault windows)
    missing: int = 0                  # replayed, not in the recording (outside fault windows)
    extra: int = 0                    # recorded, not replayed (outside fault windows)
    under_fault: int = 0              # frames set aside inside a medium fault's window
    first_mismatch_s: float | None = None
    first_detail: str = ""            # what differed first: signals recorded -> replayed, or the frame missing
    max_abs_diff: dict = field(default_factory=dict)   # signal -> max |replayed - recorded|
    ignored_signals: tuple = ()       # wall-clock signals left out

    @property
    def ok(self) -> bool:
        return self.compared > 0 and self.identical == self.compared and not self.missing and not self.extra


@dataclass(frozen=True)
class FaultWindow:
    kind: str
    target: str
    start_s: float
    end_s: float                      # inf: to the end of the run
    ids: frozenset | None             # message IDs it touches; None: every message (babble)

    def covers(self, can_id: int, t_s: float) -> bool:
        return self.start_s - 1e-9 <= t_s <= self.end_s + 1e-9 and (self.ids is None or can_id in self.ids)


def fault_windows(rec, db) -> list[FaultWindow]:
    """The medium faults of the recorded run as windows over message IDs."""
    from hil_sim.core.faults import MEDIUM_KINDS

    specs = []
    for f in (rec.meta or {}).get("faults") or []:
        if isinstance(f, dict) and f.get("kind") in MEDIUM_KINDS:
            specs.append(f)
    for e in rec.events or []:       # `hil-sim inject` at run time: only in the events
        if e.get("kind") == "fault_activated" and isinstance(e.get("spec"), dict) \
                and e["spec"] not in specs and e["spec"].get("kind") in MEDIUM_KINDS:
            specs.append(e["spec"])
    by_name = {m.name: m.frame_id for m in db.messages}
    by_node: dict[str, set] = {}
    for m in db.messages:
        for n in m.senders or ():
            by_node.setdefault(n, set()).add(m.frame_id)
    # a wall-clock bench's fault times are the vehicle's: on the recording's (bus) time line they
    # count from its time 0 (the bus server's ``fault_origin``, its last estimate; 0 on the virtual clock)
    from hil_sim.recording.origin import vehicle_origin_s

    origin = vehicle_origin_s(rec)
    out = []
    for s in specs:
        kind, target = str(s.get("kind")), str(s.get("target", ""))
        start = float(s.get("start_s") or 0.0) + origin
        end = s.get("end_s")
        end = float("inf") if end is None else float(end) + origin
        params = s.get("params") or {}
        if kind == "delay":
            end += float(params.get("ms", 0.0)) / 1000.0
        if kind == "babble":
            ids = None
        elif target in by_name:
            ids = frozenset({by_name[target]})
        elif target in by_node:
            ids = frozenset(by_node[target])
        else:
            try:
                ids = frozenset({int(target, 0)})
            except ValueError:
                ids = None
        out.append(FaultWindow(kind, target, start, end, ids))
    return out


def _tolerance_s(message) -> float:
    from hil_sim.core.dbc import cycle_time_s

    c = cycle_time_s(message) if message is not None else None
    return c / 2 if c else DEFAULT_TOLERANCE_S


def pair_frames(rec_t: list[float], rep_t: list[float], tol_s: float) -> tuple[list, list, list]:
    """(pairs (i_rec, j_rep), unmatched recorded indexes, unmatched replayed indexes): each
    recorded time pairs with the nearest unused replayed time within ``tol_s``."""
    pairs, un_rec, used = [], [], set()
    for i, t in enumerate(rec_t):
        k = bisect.bisect_left(rep_t, t - tol_s)
        best, best_d = None, None
        while k < len(rep_t) and rep_t[k] <= t + tol_s:
            if k not in used:
                d = abs(rep_t[k] - t)
                if best_d is None or d < best_d:
                    best, best_d = k, d
            k += 1
        if best is None:
            un_rec.append(i)
        else:
            used.add(best)
            pairs.append((i, best))
    un_rep = [j for j in range(len(rep_t)) if j not in used]
    return pairs, un_rec, un_rep


def compare_outputs(recorded: dict, replayed: dict, db, *, start_s: float, end_s: float,
                    faults: list[FaultWindow] = (), include_wallclock: bool = False) -> list[MessageDiff]:
    """Diff per output message. ``recorded`` / ``replayed``: frame ID -> list of ``(t_s, data)``
    in time order; only frames with ``start_s <= t <= end_s`` count (the ends of the window get
    the pairing tolerance: a frame whose partner lies just outside is not a difference)."""
    from hil_sim.core.dbc import wallclock_signals

    diffs = []
    for fid in sorted(set(recorded) | set(replayed)):
        try:
            m = db.get_message_by_frame_id(fid)
            name = m.name
        except KeyError:
            m, name = None, hex(fid)
        tol = _tolerance_s(m)
        ignored = () if include_wallclock or m is None else tuple(sorted(wallclock_signals(m)))
        a = [x for x in recorded.get(fid, []) if start_s - 1e-9 <= x[0] <= end_s + 1e-9]
        b = [x for x in replayed.get(fid, []) if start_s - 1e-9 <= x[0] <= end_s + 1e-9]
        d = MessageDiff(name, recorded=len(a), replayed=len(b), ignored_signals=ignored)
        pairs, un_a, un_b = pair_frames([x[0] for x in a], [x[0] for x in b], tol)

        def faulted(t: float) -> bool:
            return any(w.covers(fid, t) for w in faults)

        def at_edge(t: float) -> bool:
            return t < start_s + tol or t > end_s - tol

        for i in un_a:
            if faulted(a[i][0]):
                d.under_fault += 1
            elif not at_edge(a[i][0]):
                d.extra += 1
        for j in un_b:
            if faulted(b[j][0]):
                d.under_fault += 1
            elif not at_edge(b[j][0]):
                d.missing += 1
        for i, j in pairs:
            (ta, da), (tb, db_) = a[i], b[j]
            if faulted(ta) or faulted(tb):
                d.under_fault += 1
                continue
            d.compared += 1
            if _same(m, bytes(da), bytes(db_), ignored):
                d.identical += 1
                continue
            if d.first_mismatch_s is None:
                d.first_mismatch_s = ta
                d.first_detail = _detail(m, bytes(da), bytes(db_))
            if m is not None:
                _signal_diffs(m, bytes(da), bytes(db_), d.max_abs_diff)
        if d.first_mismatch_s is None and (d.missing or d.extra):
            t_bad = [a[i][0] for i in un_a if not faulted(a[i][0]) and not at_edge(a[i][0])] + \
                    [b[j][0] for j in un_b if not faulted(b[j][0]) and not at_edge(b[j][0])]
            if t_bad:
                d.first_mismatch_s = min(t_bad)
                d.first_detail = ("not replayed" if d.first_mismatch_s in [a[i][0] for i in un_a]
                                  else "not in the recording")
        elif d.first_mismatch_s is not None and (d.missing or d.extra):
            d.first_detail += f"; {d.missing} missing, {d.extra} extra"
        diffs.append(d)
    return diffs


def _same(m, a: bytes, b: bytes, ignored: tuple) -> bool:
    if a == b:
        return True
    if not ignored or m is None:
        return False
    try:
        va = m.decode(a, decode_choices=False)
        vb = m.decode(b, decode_choices=False)
    except Exception:  # noqa: BLE001 - undecodable: a mismatch
        return False
    skip = set(ignored) | {"CRC"}           # the E2E CRC covers the ignored signals
    return all(vb.get(k) == v for k, v in va.items() if k not in skip)


def _detail(m, a: bytes, b: bytes, most: int = 2) -> str:
    """The first differing signals as ``name rec -> rep`` (raw bytes when undecodable)."""
    try:
        va = m.decode(a, decode_choices=False)
        vb = m.decode(b, decode_choices=False)
    except Exception:  # noqa: BLE001 - not in the DBC or undecodable
        return f"{a.hex()} -> {b.hex()}"
    parts = [f"{k} {v:g} -> {vb.get(k):g}" for k, v in va.items() if vb.get(k) != v and k != "CRC"]
    return ", ".join(parts[:most]) + (f" (+{len(parts) - most})" if len(parts) > most else "") or "CRC only"


def _signal_diffs(m, a: bytes, b: bytes, out: dict) -> None:
    try:
        va = m.decode(a, decode_choices=False)
        vb = m.decode(b, decode_choices=False)
    except Exception:  # noqa: BLE001 - undecodable: counted as a mismatch only
        return
    for sig, v in va.items():
        diff = abs(float(vb.get(sig, v)) - float(v))
        if diff > out.get(sig, 0.0):
            out[sig] = diff


def print_diffs(title: str, diffs: list[MessageDiff], identical: bool) -> None:
    """The table of first differences, then one verdict line."""
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title)
    for col in ("message", "recorded", "replayed", "identical", "missing", "extra", "under fault",
                "first difference [s]", "there (recorded -> replayed)", "largest signal difference"):
        t.add_column(col)
    for d in diffs:
        worst = max(d.max_abs_diff.items(), key=lambda kv: kv[1]) if d.max_abs_diff else None
        t.add_row(d.name, str(d.recorded), str(d.replayed), f"{d.identical}/{d.compared}",
                  str(d.missing), str(d.extra), str(d.under_fault),
                  "-" if d.first_mismatch_s is None else f"{d.first_mismatch_s:.3f}",
                  d.first_detail or "-",
                  "-" if worst is None else f"{worst[0]}: {worst[1]:.4g}")
    Console(width=max(160, Console().width)).print(t)
    ignored = sorted({s for d in diffs for s in d.ignored_signals})
    if ignored:
        print(f"left out as wall-clock measurements (--include-wallclock compares them): {', '.join(ignored)}")
    print("outputs identical to the recording" if identical else "OUTPUTS DIFFER from the recording")
