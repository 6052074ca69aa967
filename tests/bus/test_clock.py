"""The virtual clock barrier alone (no sockets)."""
from __future__ import annotations

from hil_sim.bus.clock import VirtualClock

MS = 1_000_000


def test_tick_goes_straight_to_the_earliest_wake_on_the_grid():
    vc = VirtualClock()
    vc.join("plant", 0.0)
    vc.join("vcu", 0.0)
    assert not vc.barrier_free()
    vc.done("plant", 0)
    vc.done("vcu", 0)
    assert vc.barrier_free() and vc.next_tick() == 0           # the first tick may be at t=0
    assert sorted(vc.open(0, 0.0)) == ["plant", "vcu"]
    vc.done("plant", 10 * MS)
    assert not vc.barrier_free()
    vc.done("vcu", 4_200_000)                                  # 4.2 ms -> 5 ms grid point
    assert vc.next_tick() == 5 * MS
    assert vc.open(5 * MS, 0.0) == ["vcu"]
    vc.done("vcu", 5 * MS)                                     # a wake in the past: next grid point
    assert vc.next_tick() == 6 * MS


def test_expect_holds_the_first_tick_and_none_wake_follows_others():
    vc = VirtualClock(expect=2)
    vc.join("a", 0.0)
    vc.done("a", 0)
    assert not vc.barrier_free()                               # only 1 of 2 joined
    vc.join("b", 0.0)
    vc.done("b", None)                                         # no wake of its own
    assert vc.barrier_free() and vc.next_tick() == 0
    assert vc.open(0, 0.0) == ["a", "b"]
    vc.done("a", 3 * MS)
    vc.done("b", None)
    assert vc.open(vc.next_tick(), 0.0) == ["a", "b"]          # b runs in a's ticks
    vc.leave("a")
    assert not vc.barrier_free()                               # b still runs its tick
    vc.done("b", None)
    assert vc.barrier_free() and vc.next_tick() is None        # nobody wants a wake: idle


def test_leaving_releases_the_barrier_and_deadlines_find_the_silent():
    vc = VirtualClock(timeout_s=0.5, join_timeout_s=5.0)
    vc.join("a", 100.0)
    vc.join("b", 100.0)
    vc.done("a", 0)
    vc.done("b", 0)
    vc.open(0, 100.0)
    vc.done("a", MS)
    assert vc.expired(100.4) == [] and vc.next_deadline == 100.5
    assert vc.expired(100.6) == [("b", True)]
    vc.leave("b")
    assert vc.barrier_free() and vc.next_tick() == MS
    vc.join("late", 200.0)       # after the first tick a joiner has the tick timeout, not the join one
    assert vc.expired(200.4) == [] and vc.expired(200.6) == [("late", False)]


def test_no_tick_after_the_end():
    vc = VirtualClock(end_ns=2 * MS)
    vc.join("a", 0.0)
    vc.done("a", 0)
    for t in (0, MS, 2 * MS):
        assert vc.next_tick() == t
        vc.open(t, 0.0)
        vc.done("a", t + MS)
    assert vc.next_tick() is None
