"""Fault memory (first/last occurrence, count) and mode transitions."""
from __future__ import annotations

import pytest

from ecu.common.dtc import FaultMemory
from ecu.common.modes import ModeManager


def test_dtc_first_last_count():
    changes = []
    fm = FaultMemory(on_change=lambda d, t: changes.append((d.code, d.active, t)))
    fm.define("U0121", "lost communication with ESC")
    assert not fm.set("U0121", False, 0.1)            # not active: no change
    assert fm.set("U0121", True, 1.0)
    assert not fm.set("U0121", True, 1.5)              # still active
    assert fm.active() == ["U0121"] and fm.count_active() == 1
    assert fm.set("U0121", False, 2.0)
    d = fm.get("U0121")
    assert d.status == "stored" and d.count == 1 and d.first_s == 1.0 and d.last_s == 1.0
    assert d.cleared_s == 2.0
    fm.set("U0121", True, 3.0)
    assert (d.count, d.first_s, d.last_s, d.status) == (2, 1.0, 3.0, "active")
    assert changes == [("U0121", True, 1.0), ("U0121", False, 2.0), ("U0121", True, 3.0)]
    assert d.as_dict()["description"] == "lost communication with ESC"


def test_dtc_undefined_code_and_clear():
    fm = FaultMemory()
    fm.set("C1234", True, 0.5, description="sensor")
    fm.set("U0100", True, 0.6)
    fm.set("U0100", False, 0.7)
    assert [d.code for d in fm.entries()] == ["C1234", "U0100"]
    fm.clear()
    assert fm.stored() == ["C1234"]          # active DTCs survive a clear
    assert fm.get("U0100").count == 0


def test_modes_most_severe_reason_wins():
    log = []
    mm = ModeManager(on_change=lambda o, n, r, t: log.append((o, n, sorted(r), t)))
    assert mm.mode == "normal"
    mm.request("imu_timeout", "degraded", True, 1.0)
    mm.request("req_timeout", "safe", True, 1.1)
    mm.request("imu_timeout", "degraded", True, 1.2)          # repeated: no event
    mm.request("req_timeout", "safe", False, 2.0)
    mm.clear("imu_timeout", 3.0)
    assert log == [("normal", "degraded", ["imu_timeout"], 1.0),
                   ("degraded", "safe", ["imu_timeout", "req_timeout"], 1.1),
                   ("safe", "degraded", ["imu_timeout"], 2.0),
                   ("degraded", "normal", [], 3.0)]
    assert mm.transitions == 4 and mm.since_s == 3.0 and mm.level == 0


def test_modes_latch_safe():
    mm = ModeManager(latch_safe=True)
    mm.request("x", "safe", True, 1.0)
    mm.request("x", "safe", False, 2.0)
    assert mm.mode == "safe"
    mm.reset(3.0)
    assert mm.mode == "normal"


def test_modes_reject_unknown():
    with pytest.raises(ValueError, match="expected one of"):
        ModeManager().request("x", "limp", True, 0.0)


def test_modes_batch_is_one_change():
    log = []
    mm = ModeManager(on_change=lambda o, n, r, t: log.append((o, n, sorted(r))))
    with mm.batch(1.0):
        mm.request("a", "degraded", True, 1.0)
        mm.request("b", "safe", True, 1.0)
        assert mm.mode == "normal"             # evaluated when the batch ends
    assert log == [("normal", "safe", ["a", "b"])]


def test_modes_unchanged_request_changes_nothing():
    log = []
    mm = ModeManager(on_change=lambda o, n, r, t: log.append((o, n, sorted(r), t)))
    assert mm.request("a", "degraded", False, 0.5) == "normal"   # withdrawing what is not there
    assert mm.request("a", "normal", True, 0.6) == "normal"      # normal is never a reason
    assert mm.reasons == {} and mm.transitions == 0
    assert mm.request("a", "degraded", True, 1.0) == "degraded"
    assert mm.request("a", "degraded", True, 2.0) == "degraded"  # the same again: since_s stays
    assert mm.since_s == 1.0
    with mm.batch(3.0):
        assert mm.request("b", "safe", True, 3.0) == "degraded"  # in a batch: the mode before
        assert mm.request("b", "safe", True, 3.0) == "degraded"
        assert mm.request("b", "safe", False, 3.0) == "degraded"
    assert log == [("normal", "degraded", ["a"], 1.0)] and mm.reasons == {"a": "degraded"}
    mm.request("a", "safe", True, 4.0)                               # a changed mode is a change
    assert mm.mode == "safe" and mm.transitions == 2
