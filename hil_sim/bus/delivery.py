"""Delivery of the medium's frames to the bus server's clients.

`DeliveryMixin` (a part of `hil_sim.bus.server.BusServer`): the frames the medium model
(:mod:`hil_sim.bus.medium`: timing, arbitration, faults) has carried are packed once per
frame (and once for the sender's own copy) and queued, in order, for the CAN clients
whose filters take them (`_route`, cached per (ID, flags, sender) in ``_routes``); a
client past its queue limit counts an overrun instead, a lossless one up to its hard limit.
An in-process link's receiver (``Peer.lane``) gets the frame as a tuple of the same fields
``(timestamp_s, id, flags, dlc, sender, data)`` instead of its packed record.
"""
from __future__ import annotations

from . import protocol as P
from .peer import Peer
from .sessions import LAZY_MAX_RECORDS

MAX_ROUTES = 4096          # cached receiver lists per (id, flags, sender); cleared when full


class DeliveryMixin:
    """Frames from the medium into the receivers' queues (see the module docstring)."""

    def _deliver(self, delivered) -> None:
        if not delivered:
            return
        routes = self._routes
        pack = P.FRAME_HEAD.pack
        size = P.FRAME_BODY.size
        virtual = self.clock == "virtual"
        dirty, lazy = self._dirty, self._lazy
        for end_ns, f in delivered:
            key = (f.can_id, f.flags, f.sender)
            route = routes.get(key)
            if route is None:
                if len(routes) >= MAX_ROUTES:        # e.g. a sender sweeping extended IDs
                    routes.clear()
                route = routes[key] = self._route(*key)
            if not route:
                continue
            data = f.data
            rec = own = tup = own_tup = None
            for c, is_own in route:
                if c.lane:                   # in-process link: the record's fields, not its bytes
                    if is_own:
                        if own_tup is None:
                            own_tup = (end_ns / 1e9, f.can_id, f.flags | P.F_OWN, f.dlc, f.sender, data)
                        r = own_tup
                    else:
                        if tup is None:
                            tup = (end_ns / 1e9, f.can_id, f.flags, f.dlc, f.sender, data)
                        r = tup
                elif is_own:
                    if own is None:
                        own = pack(size + len(data), P.FRAME, end_ns / 1e9, f.can_id, f.flags | P.F_OWN,
                                   f.dlc, f.sender) + data
                    r = own
                else:
                    if rec is None:
                        rec = pack(size + len(data), P.FRAME, end_ns / 1e9, f.can_id, f.flags, f.dlc,
                                   f.sender) + data
                    r = rec
                chunks = c.chunks
                n = len(chunks)
                if n >= c.limit and (not c.lossless or n >= c.hard):
                    if not c.blocked:
                        self._flush(c)       # hand what we can to the kernel first
                    chunks = c.chunks
                    n = len(chunks)
                    if c.cid not in self._clients or n >= (c.hard if c.lossless else c.limit):
                        c.overruns += 1
                        continue
                chunks.append(r)
                c.rx_frames += 1
                # self._mark(c), inline (once per frame and receiver)
                if not virtual or n + 1 >= LAZY_MAX_RECORDS:
                    dirty[c] = None
                elif not c.clocked:
                    lazy[c] = None

    def _route(self, can_id: int, flags: int, sender: int) -> tuple[tuple[Peer, bool], ...]:
        """The CAN clients a frame goes to, in order, each with whether it gets the sender's own
        copy (``receive_own``). Cached in ``_routes``; a change of the CAN clients or of a
        filter clears the cache."""
        out = []
        for c in self._can_clients:
            is_own = c.cid == sender
            if is_own and not c.receive_own:
                continue
            if c.filters is not None and not c.matches(can_id, flags):
                continue
            out.append((c, is_own))
        return tuple(out)
