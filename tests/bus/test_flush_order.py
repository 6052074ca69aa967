"""The bus server hands out the clients' queues in the order the clients were marked, not in the
order of their hashes (memory addresses): the side records that in-process tasks publish in one
tick reach the monitors (the recording's /events) in the order the tasks joined, in every run.

Each test is run with the clients made in one order and in the reverse order: with a set of
clients (its order set by the hashes, whatever the order of insertion) at least one of the two
would come out in the wrong order."""
from __future__ import annotations

import selectors
import time

import pytest

from hil_sim.bus.local import LocalServer
from hil_sim.bus.peer import Peer
from hil_sim.bus.server import BusServer

NAMES = [f"N{i}" for i in range(8)]


class _Sink:
    """What a `Peer` writes to: notes which client wrote, in order."""

    def __init__(self, name: str, log: list) -> None:
        self.name, self.log = name, log

    def fileno(self) -> int:
        return -1

    def send(self, data) -> int:
        self.log.append(self.name)
        return len(data)

    def close(self) -> None:
        pass


@pytest.mark.parametrize("order", ["forward", "reverse"])
def test_flush_all_writes_in_the_order_clients_were_marked(order):
    srv = BusServer(channel="tordr", name_to_id={}, clock="virtual")
    log: list[str] = []
    peers = []
    for i, name in enumerate(NAMES):
        c = Peer(_Sink(name, log), 100 + i)
        c.node, c.clocked = name, i % 2 == 0          # clocked ones go straight to _dirty, others wait
        srv._clients[c.cid] = c
        peers.append(c)
    marks = peers if order == "forward" else peers[::-1]
    for c in marks:
        c.chunks.append(b"x")
        if c.clocked:
            srv._dirty[c] = None                    # as `_open_tick` marks a tick's participants
        else:
            srv._mark(c)                            # a monitor's record: batched in `_lazy`
    srv._dirty[marks[0]] = None                     # marked again: keeps its place
    assert list(srv._lazy) == [c for c in marks if not c.clocked]
    srv._flush_lazy(force=True)
    srv._flush_all()
    clocked = [c.node for c in marks if c.clocked]
    assert log == clocked + [c.node for c in marks if not c.clocked]
    assert not srv._dirty and not srv._lazy
    srv._sel = selectors.DefaultSelector()
    srv._dirty[peers[1]] = srv._lazy[peers[1]] = srv._dirty[peers[2]] = None
    srv._drop(peers[1], "test")                     # a dropped client leaves both
    assert list(srv._dirty) == [peers[2]] and not srv._lazy
    srv._sel.close()


@pytest.mark.parametrize("order", ["forward", "reverse"])
def test_side_records_of_one_tick_reach_the_monitor_in_join_order(sockdir, order):
    """Eight clocked in-process tasks publish a side record in each of their ticks: the monitor
    gets each tick's records in the order the tasks joined (spawned), in both spawn orders."""
    import can

    names = NAMES if order == "forward" else NAMES[::-1]
    srv = LocalServer(channel="tordl" + order[0], expect_participants=len(names), name_to_id={}).start_thread()
    mon: list = []

    def node(name: str):
        def main() -> None:
            bus = can.Bus(interface="hilsim", channel=srv.channel, node=name, clocked=True)
            t = bus.clock_wait(0.0)
            for k in range(5):
                bus.publish_side("/test/order", {"node": name, "k": k})
                t = bus.clock_wait(t + 0.001)
            bus.shutdown()
        return main

    def start() -> None:
        mon.append(can.Bus(interface="hilsim", channel=srv.channel, node="MON", monitor=True, lossless=True))
        for name in names:
            srv.spawn(name, node(name))

    def drain() -> list:
        srv._flush_lazy(force=True)                 # the monitor's batch, at once
        srv._flush_all()
        got = list(iter(lambda: mon[0].recv_side(0), None))
        mon[0].shutdown()
        return got

    try:
        srv._in_loop(start)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and any(t.alive for t in srv.tasks):
            time.sleep(0.01)
        side = srv._in_loop(drain)
    finally:
        srv.stop()
    assert all(t.exit_code == 0 for t in srv.tasks), [(t.name, t.exit_code, t.error) for t in srv.tasks]
    got = [(p["k"], p["node"]) for topic, _t, p in side if topic == "/test/order"]
    assert got == [(k, name) for k in range(5) for name in names]
