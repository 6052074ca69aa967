"""Fault memory: diagnostic trouble codes with ISO 14229-1 status bits, aging and NVM.

A DTC (code like ``"U0121"``) is *active* while its fault condition holds and
*stored* once it has been active since the last clear. Besides these two flags
every DTC keeps the ISO 14229-1 (annex D) status byte `Dtc.status_byte`:

=====  =====================================  ==========================================
bit    name                                   kept here as
=====  =====================================  ==========================================
0x01   testFailed                             the condition holds (= ``active``)
0x02   testFailedThisOperationCycle           failed since this operation cycle started
0x04   pendingDTC                             failed this or the previous operation cycle
0x08   confirmedDTC                           failed, and not aged out since (confirmed
                                              at the first failure: the RX supervision
                                              already debounces)
0x10   testNotCompletedSinceLastClear         no test result since the last clear
0x20   testFailedSinceLastClear               failed since the last clear (= ``stored``)
0x40   testNotCompletedThisOperationCycle     no test result in this operation cycle
0x80   warningIndicatorRequested              not supported (no warning lamp)
=====  =====================================  ==========================================

An operation cycle is one power-up of the ECU (process start or ECUReset):
`FaultMemory.start_operation_cycle`. A confirmed DTC whose test passed through a
whole cycle ages by one; after ``aging_cycles`` such cycles confirmedDTC clears.
``count`` is the occurrence counter (inactive -> active transitions), ``first_s``
and ``last_s`` the times of the first and the latest occurrence, ``snapshot`` and
``last_snapshot`` the freeze frames taken then (``snapshot_fn``).

With a `store` (`ecu.common.nvm`), every change is written through at once, so a
process that dies (SIGKILL) loses nothing; `FaultMemory.load` reads it back.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable

TF, TFTOC, PDTC, CDTC, TNCSLC, TFSLC, TNCTOC, WIR = (1 << i for i in range(8))
STATUS_BITS = {TF: "testFailed", TFTOC: "testFailedThisOperationCycle", PDTC: "pendingDTC",
               CDTC: "confirmedDTC", TNCSLC: "testNotCompletedSinceLastClear",
               TFSLC: "testFailedSinceLastClear", TNCTOC: "testNotCompletedThisOperationCycle",
               WIR: "warningIndicatorRequested"}
STATUS_AVAILABILITY_MASK = TF | TFTOC | PDTC | CDTC | TNCSLC | TFSLC | TNCTOC
STATUS_AFTER_CLEAR = TNCSLC | TNCTOC          # ISO 14229-1 D.2: the status of a cleared DTC
_SAE_SYSTEM = {"P": 0, "C": 1, "B": 2, "U": 3}
_SYSTEM_LETTER = "PCBU"


def dtc_number(code: str, failure_type: int = 0x00) -> int:
    """SAE J2012 code -> the 3-byte UDS DTC: ``"U0100"`` -> 0xC10000 (failure type byte 0x00)."""
    if len(code) != 5 or code[0] not in _SAE_SYSTEM or code[1] not in "0123":
        raise ValueError(f"DTC {code!r}: expected a letter P/C/B/U, a digit 0-3 and 3 hex digits")
    try:
        low = int(code[2:], 16)
    except ValueError:
        raise ValueError(f"DTC {code!r}: expected a letter P/C/B/U, a digit 0-3 and 3 hex digits") from None
    two = (_SAE_SYSTEM[code[0]] << 14) | (int(code[1]) << 12) | low
    return (two << 8) | (failure_type & 0xFF)


def dtc_code(number: int) -> str:
    """The 3-byte UDS DTC -> its SAE J2012 code (failure type byte dropped): 0xC10000 -> ``"U0100"``."""
    two = (int(number) >> 8) & 0xFFFF
    return f"{_SYSTEM_LETTER[two >> 14]}{(two >> 12) & 0x3}{two & 0xFFF:03X}"


def status_names(status: int) -> list[str]:
    """The names of the bits set in a status byte, lowest bit first."""
    return [name for bit, name in STATUS_BITS.items() if status & bit]


@dataclass
class Dtc:
    code: str
    description: str = ""
    active: bool = False
    stored: bool = False
    first_s: float | None = None
    last_s: float | None = None
    count: int = 0
    cleared_s: float | None = None     # time the latest occurrence went inactive
    status_byte: int = STATUS_AFTER_CLEAR
    aging: int = 0                     # operation cycles passed without failure since the last one
    snapshot: dict | None = None       # freeze frame at the first occurrence
    last_snapshot: dict | None = None  # freeze frame at the latest occurrence

    @property
    def status(self) -> str:
        """``"active"``, ``"stored"`` (occurred, not active now) or ``"none"``."""
        if self.active:
            return "active"
        return "stored" if self.stored else "none"

    @property
    def number(self) -> int:
        """The 3-byte UDS DTC number (failure type 0x00)."""
        return dtc_number(self.code)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["status"] = self.status
        return d

    def _reset(self) -> None:
        self.active = self.stored = False
        self.first_s = self.last_s = self.cleared_s = None
        self.count = self.aging = 0
        self.status_byte = STATUS_AFTER_CLEAR
        self.snapshot = self.last_snapshot = None


DtcCallback = Callable[[Dtc, float], None]
_PERSISTED = ("active", "stored", "first_s", "last_s", "count", "cleared_s", "status_byte", "aging",
              "snapshot", "last_snapshot")


class FaultMemory:
    """DTC storage of one ECU. ``on_change(dtc, now_s)`` fires on every
    activation and deactivation. ``store``: an NVM section (``ecu.common.nvm``)
    written on every change; ``snapshot_fn()``: the freeze frame dict taken at a
    DTC's first occurrence; ``aging_cycles``: passing operation cycles until a
    confirmed DTC ages out."""

    def __init__(self, on_change: DtcCallback | None = None, *, store=None,
                 snapshot_fn: Callable[[], dict] | None = None, aging_cycles: int = 3) -> None:
        self._dtcs: dict[str, Dtc] = {}
        self.on_change = on_change
        self.store = store
        self.snapshot_fn = snapshot_fn
        self.aging_cycles = int(aging_cycles)
        self.setting_enabled = True        # UDS ControlDTCSetting (a tester's; the default session sets it again)
        self.cycle_closed = False          # the operation cycle has ended (RunWindow): until the next power-up
        self._untested = False             # some defined DTC has no test result this cycle
        self._completed: list = []         # the code collections tests_completed completed (see there)

    # -- definition and monitoring ------------------------------------------------------------

    def define(self, code: str, description: str) -> Dtc:
        """Register a DTC with its description (optional; `set` creates unknown codes)."""
        d = self._dtcs.get(code)
        if d is None:
            d = self._dtcs[code] = Dtc(code, description)
            self._untested, self._completed = True, []
        elif description:
            d.description = description
        return d

    def set(self, code: str, active: bool, now_s: float, description: str | None = None) -> bool:
        """Report the fault condition of ``code``; returns True when its state changed.
        While the memory is not `recording` nothing changes."""
        if not self.recording:
            return False
        d = self._dtcs.get(code)
        if d is None:
            d = self.define(code, description or "")
        elif description and not d.description:
            d.description = description
        if active == d.active:
            return False
        d.active = active
        s = d.status_byte & ~(TNCSLC | TNCTOC)
        if active:
            d.stored = True
            d.count += 1
            d.aging = 0
            snap = {"t_s": now_s, **self.snapshot_fn()} if self.snapshot_fn is not None else None
            if d.first_s is None:
                d.first_s = now_s
                d.snapshot = snap
            d.last_s = now_s
            d.last_snapshot = snap
            s |= TF | TFTOC | PDTC | CDTC | TFSLC
        else:
            d.cleared_s = now_s
            s &= ~TF
        d.status_byte = s
        self._save()
        if self.on_change is not None:
            self.on_change(d, now_s)
        return True

    @property
    def recording(self) -> bool:
        """Statuses may change: the DTC setting is on (UDS ControlDTCSetting) and the operation
        cycle is open. Two flags, as they have two owners: a tester turns the DTC setting off and
        on (and the default session turns it on again, ISO 14229-1), while the end of the bench's
        run (`ecu.common.diagnostics.RunWindow`) closes the cycle for good; nothing a tester does
        opens it again (a new power-up builds a new fault memory)."""
        return self.setting_enabled and not self.cycle_closed

    @property
    def untested(self) -> bool:
        """Some DTC has no test result in this operation cycle (see `tests_completed`)."""
        return self._untested

    def tests_completed(self, codes, now_s: float) -> None:
        """The monitors of ``codes`` produced a result this cycle: clear their
        testNotCompleted bits. Cheap after the first call of a cycle: a ``codes`` object
        completed before, with no testNotCompleted bit set since (a new DTC, a new operation
        cycle, a clear, a load), is done already (its DTCs' bits are clear; `set` only clears
        them). Several monitors (RX supervision, plausibility) each pass their own object."""
        if not self._untested or not self.recording:
            return
        for done in self._completed:
            if done is codes:
                return
        changed = False
        for code in codes:
            d = self._dtcs.get(code)
            if d is not None and d.status_byte & (TNCSLC | TNCTOC):
                d.status_byte &= ~(TNCSLC | TNCTOC)
                changed = True
        self._untested = any(d.status_byte & TNCTOC for d in self._dtcs.values())
        self._completed.append(codes)
        if changed:
            self._save()

    # -- operation cycles, clear ------------------------------------------------------------------

    def start_operation_cycle(self) -> None:
        """A new power-up: age the DTCs whose test passed through the last cycle, drop
        pendingDTC where it did not fail, reset the this-cycle bits. The fault conditions are
        unknown until the monitors run again (testFailed 0, not completed this cycle)."""
        for d in self._dtcs.values():
            s = d.status_byte
            completed_passed = not s & (TFTOC | TNCTOC)
            if completed_passed:
                s &= ~PDTC
                if s & CDTC:
                    d.aging += 1
                    if d.aging >= self.aging_cycles:
                        s &= ~CDTC
            d.status_byte = (s & ~(TF | TFTOC)) | TNCTOC
            d.active = False
        self._untested, self._completed = bool(self._dtcs), []
        self._save()

    def clear(self) -> None:
        """Forget stored occurrences (a bench 'clear DTC'); active ones stay active."""
        for d in self._dtcs.values():
            d.stored = d.active
            if not d.active:
                d.count = 0
                d.first_s = d.last_s = d.cleared_s = None
        self._save()

    def clear_diagnostic_information(self, codes=None) -> list[str]:
        """ISO 14229-1 ClearDiagnosticInformation of ``codes`` (None: all): status back to
        0x50, counters and freeze frames erased. A fault still present sets the DTC again at
        its monitor's next result. Returns the codes cleared."""
        targets = list(self._dtcs) if codes is None else [c for c in codes if c in self._dtcs]
        for code in targets:
            self._dtcs[code]._reset()
        if targets:
            self._untested, self._completed = True, []
            self._save()
        return targets

    # -- queries -------------------------------------------------------------------------------------

    def get(self, code: str) -> Dtc | None:
        return self._dtcs.get(code)

    def defined(self) -> list[Dtc]:
        """Every known DTC (occurred or not), sorted by code."""
        return [self._dtcs[c] for c in sorted(self._dtcs)]

    def is_active(self, code: str) -> bool:
        d = self._dtcs.get(code)
        return bool(d and d.active)

    def active(self) -> list[str]:
        """Codes active now, sorted."""
        return sorted(c for c, d in self._dtcs.items() if d.active)

    def stored(self) -> list[str]:
        """Codes that occurred at least once, sorted."""
        return sorted(c for c, d in self._dtcs.items() if d.stored)

    def entries(self) -> list[Dtc]:
        """Every DTC that occurred (active or stored), sorted by code."""
        return [self._dtcs[c] for c in self.stored()]

    def count_active(self) -> int:
        return sum(1 for d in self._dtcs.values() if d.active)

    # -- NVM -------------------------------------------------------------------------------------------

    def snapshot_state(self) -> dict:
        """What the NVM keeps: code -> persisted fields of every DTC with a status."""
        return {c: {k: getattr(d, k) for k in _PERSISTED} | {"description": d.description}
                for c, d in sorted(self._dtcs.items())}

    def load(self, state: dict | None) -> None:
        """Restore `snapshot_state` output (unknown fields ignored, bad entries skipped)."""
        for code, fields in (state or {}).items():
            if not isinstance(fields, dict):
                continue
            d = self.define(str(code), str(fields.get("description") or ""))
            for k in _PERSISTED:
                if k in fields:
                    setattr(d, k, fields[k])
            d.status_byte = int(d.status_byte) & 0xFF
            d.count, d.aging = int(d.count), int(d.aging)
            self._completed = []

    def _save(self) -> None:
        if self.store is not None:
            self.store.put("dtcs", self.snapshot_state())
