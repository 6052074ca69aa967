"""The virtual clock's barrier: which tick opens next and who must run in it (pure state, no I/O).

Time is integer nanoseconds; ticks lie on a grid (1 ms). Each participant is
either *outstanding* (the barrier waits for its ``done``: after it joined, or
after a tick it was due in) or waiting for its requested wake. When none is
outstanding, the next tick is the earliest requested wake rounded up to the
grid, and later than the last tick (the first tick may be at the current
time). The participants due in a tick are those whose wake is at or before it,
plus those that asked for no wake of their own (``None``). ``expect=N`` holds
the first tick until N participants have joined; ``end_ns`` stops the clock:
no tick opens after it, so a run ends at the same virtual time whenever its
processes are stopped. Wall-clock deadlines
(``timeout_s`` per tick, ``join_timeout_s`` for the first ``done`` before the
first tick; a participant joining later has ``timeout_s``) find participants
that stopped answering.
"""
from __future__ import annotations

GRID_NS = 1_000_000


class _Participant:
    __slots__ = ("outstanding", "next_wake", "joined", "deadline")

    def __init__(self, deadline: float) -> None:
        self.outstanding = True
        self.next_wake: int | None = None
        self.joined = False
        self.deadline = deadline


class VirtualClock:
    """Barrier of clocked participants, keyed by any hashable (the server uses client ids)."""

    def __init__(self, grid_ns: int = GRID_NS, expect: int = 0, timeout_s: float = 10.0,
                 join_timeout_s: float = 60.0, end_ns: int | None = None) -> None:
        self.grid_ns = grid_ns
        self.end_ns = end_ns
        self.expect = expect
        self.timeout_s = timeout_s
        self.join_timeout_s = join_timeout_s
        self.now_ns = 0
        self.ticks = 0
        self.opened = False
        self._p: dict = {}
        self.n_outstanding = 0
        self.next_deadline = float("inf")   # earliest wall deadline among outstanding participants

    def __len__(self) -> int:
        return len(self._p)

    def __contains__(self, key) -> bool:
        return key in self._p

    @property
    def joined(self) -> int:
        return sum(1 for p in self._p.values() if p.joined)

    def has_joined(self, key) -> bool:
        return self._p[key].joined

    def join(self, key, wall_s: float) -> None:
        """A participant registers; the barrier waits for its first ``done``."""
        p = _Participant(wall_s + (self.timeout_s if self.opened else self.join_timeout_s))
        self._p[key] = p
        self.n_outstanding += 1
        self.next_deadline = min(self.next_deadline, p.deadline)

    def done(self, key, next_wake_ns: int | None) -> None:
        """``key`` finished its tick (or joined) and wants to run next at ``next_wake_ns``."""
        p = self._p[key]
        p.next_wake = next_wake_ns
        p.joined = True
        if p.outstanding:
            p.outstanding = False
            self.n_outstanding -= 1

    def leave(self, key) -> None:
        p = self._p.pop(key, None)
        if p is not None and p.outstanding:
            self.n_outstanding -= 1

    def barrier_free(self) -> bool:
        """No participant is outstanding (and, before the first tick, enough have joined)."""
        if self.n_outstanding:
            return False
        return self.opened or len(self._p) >= self.expect

    def next_tick(self) -> int | None:
        """Time of the tick to open when the barrier is free; None if nobody asked for a wake."""
        wakes = [p.next_wake for p in self._p.values() if p.next_wake is not None]
        if not wakes:
            return None
        g = self.grid_ns
        t = -(-min(wakes) // g) * g
        floor = (self.now_ns // g + 1) * g if self.opened else -(-self.now_ns // g) * g
        t = max(t, floor)
        if self.end_ns is not None and t > self.end_ns:
            return None
        return t

    def open(self, t_ns: int, wall_s: float) -> list:
        """Open the tick ``t_ns``; returns the keys due in it (now outstanding)."""
        self.now_ns = t_ns
        self.opened = True
        self.ticks += 1
        deadline = wall_s + self.timeout_s
        due = []
        for key, p in self._p.items():
            if p.next_wake is None or p.next_wake <= t_ns:
                p.outstanding = True
                p.deadline = deadline
                due.append(key)
        self.n_outstanding += len(due)
        if due:
            self.next_deadline = min(self.next_deadline, deadline) if self.n_outstanding > len(due) \
                else deadline
        return due

    def expired(self, wall_s: float) -> list[tuple[object, bool]]:
        """Outstanding participants past their deadline, as ``(key, joined)``; updates ``next_deadline``."""
        late, waiting = [], []
        for key, p in self._p.items():
            if p.outstanding:
                if wall_s > p.deadline:
                    late.append((key, p.joined))
                else:
                    waiting.append(p.deadline)
        self.next_deadline = min(waiting) if waiting else float("inf")
        return late
