"""What the bus server's clients ask of it: the records they send, and the control requests.

`RequestsMixin` (a part of `hil_sim.bus.server.BusServer`): `_handle` takes one validated
record (:mod:`hil_sim.bus.protocol`) of a client: a frame goes to the medium, ``DONE`` to
the clock, ``HELLO`` to admission; side-channel records need the channel's token
(``/plant/...`` only from ``truth_node``) and go to the monitors; ``FILTERS``, ``STATS``,
``EVENTS`` are answered; ``FAULTS`` and ``SHUTDOWN`` need the control role. Here too the
server's own interface for other threads of its process (`_in_loop`, `set_faults`,
`snapshot`) and its ``/events`` (`event`, medium fault transitions).
"""
from __future__ import annotations

import math
import threading

from . import protocol as P
from .admission import BusServerError
from .frame import BusFrame
from .medium_faults import FaultSet, MediumFault, MediumFaultError
from .peer import Peer


class RequestsMixin:
    """Client records, control requests, events and the thread-safe entry points (see the module docstring)."""

    def _handle(self, c: Peer, rtype: int, body: bytes, object_side: bool = False, as_dict=None) -> None:
        """One record of client ``c`` (``object_side``: a SIDE record of an in-process client
        made from a dict, `P.ObjectSide`; ``as_dict``: the dict its JSON reads back as, `P.PayloadSide`,
        handed on with the record to in-process monitors)."""
        if rtype == P.FRAME:
            self._check_frame_sender(c)
            _, can_id, flags, dlc, _, data = P.unpack_frame(body)
            self._enqueue_frame(c, can_id, flags, dlc, data)
            return
        if rtype == P.DONE:
            self._on_done(c, P.unpack_done(body))
            return
        if rtype == P.HELLO:
            if c.hello:
                raise P.ProtocolError("second HELLO")
            self._on_hello(c, P.unpack_json(body))
            return
        if not c.hello:
            raise P.ProtocolError(f"{P.TYPE_NAMES.get(rtype, rtype)} before HELLO")
        if rtype == P.SIDE:
            topic, t_ns, payload = P.unpack_side(body)
            P.check_side(topic, t_ns, payload, known_object=object_side)
            if not c.trusted:
                raise P.ProtocolError(f"side-channel record on {topic} from a connection without the "
                                      "channel's control token")
            if topic.startswith("/plant/") and c.node != self.truth_node:
                raise P.ProtocolError(f"{topic} comes only from the plant ({self.truth_node}), not {c.node}")
            stamp_ns = self.bus_time_ns() if t_ns < 0 else t_ns
            rec = P.repack_side_time(body, stamp_ns)
            if self._origin_records and topic == self.truth_topic:
                self._take_fault_origin(stamp_ns, payload)
            lane_rec = rec if as_dict is None else P.payload_side(rec, as_dict)
            for m in self._monitors:
                if m is not c or m.receive_own:
                    self._push_side(m, lane_rec if m.lane else rec)
        elif rtype == P.FILTERS:
            if c.role == "control":
                raise P.ProtocolError("FILTERS from a control connection")
            c.filters = P.parse_filters(P.unpack_json(body))
            self._routes.clear()
            self._reply(c, {"ok": True})
        elif rtype == P.STATS:
            self._reply(c, {"ok": True, "stats": self.snapshot()})
        elif rtype == P.EVENTS:
            self._reply(c, {"ok": True, "events": list(self._events)})
        elif rtype == P.FAULTS:
            if c.role != "control":
                raise P.ProtocolError(f"FAULTS from a {c.role} connection (control only)")
            raw = P.unpack_json(body) or []
            try:
                if not isinstance(raw, list):
                    raise MediumFaultError("FAULTS: expected a JSON list of medium faults")
                self.set_faults(raw)
            except (MediumFaultError, ValueError, TypeError) as exc:
                self.log.warning("faults from %s refused: %s", c.node, exc)
                self._reply(c, {"ok": False, "error": str(exc)})
            else:
                self._reply(c, {"ok": True})
        elif rtype == P.SHUTDOWN:
            if c.role != "control":
                raise P.ProtocolError(f"SHUTDOWN from a {c.role} connection (control only)")
            self.log.info("shutdown requested by %s", c.node)
            self._reply(c, {"ok": True})
            self._stop.set()
        elif rtype == P.BYE:
            self._drop(c, "said goodbye", clean=True)
        else:
            raise P.ProtocolError(f"unexpected {P.TYPE_NAMES.get(rtype, rtype)} record from a client")

    @staticmethod
    def _check_frame_sender(c: Peer) -> None:
        """A client may send frames once it said HELLO, and not as a control connection."""
        if not c.hello:
            raise P.ProtocolError("frame before HELLO")
        if c.role == "control":
            raise P.ProtocolError("frame from a control connection")

    def _enqueue_frame(self, c: Peer, can_id: int, flags: int, dlc: int, data: bytes) -> None:
        """A client's validated frame to the medium, queued at ``_arrival_ns`` (`_feed` set it:
        the open tick, or arrival). Inlined, on purpose (a measured per-frame cut), in
        sessions.SessionMixin._feed_items for an in-process lane's frames: change both together."""
        c.seq += 1
        c.tx_frames += 1
        self.medium.enqueue(BusFrame(can_id, flags & ~P.F_OWN, dlc, data, c.cid, c.node, c.seq), self._arrival_ns)

    def event(self, kind: str, t_ns: int | None = None, **fields) -> None:
        """Publish a bus event on ``/events`` to the monitors (and keep it for ``Control.events``)."""
        t = self.bus_time_ns() if t_ns is None else t_ns
        payload = {"source": "bus", "kind": kind, "t_s": t / 1e9, **fields}
        self._events.append(payload)
        if self._monitors:
            rec = P.pack_side("/events", t, payload)
            for m in self._monitors:
                self._push_side(m, rec)

    def _fault_transitions(self, t_ns: int) -> None:
        faults = self.medium.faults
        if faults:
            for fault, what in faults.transitions(t_ns):
                extra = {} if self.fault_origin == "start" else {"vehicle_t_s": (t_ns - faults.origin_ns) / 1e9}
                self.event(f"fault_{what}", t_ns=t_ns, fault=str(fault), spec=fault.to_dict(), **extra)

    def _take_fault_origin(self, stamp_ns: int, payload: bytes) -> None:
        """``fault_origin="plant"``: the plant's truth records (``plant_t_s``: the plant's time,
        stamped ``stamp_ns`` on arrival) fix the vehicle's time 0 on the bus's time line: the
        earliest stamp less plant time of its first ``ORIGIN_RECORDS`` (1 s; the first record may
        come late, its step the slowest). The medium faults given meanwhile take effect at the first
        (``fault_origin`` events: the first and the final estimate). The live rule; the recording
        side's (`hil_sim.recording.origin.vehicle_origin_s`: the last event, else the truth records)
        mirrors it: change both together."""
        try:
            plant_t_s = float(P.unpack_json(payload).get("plant_t_s"))
        except (AttributeError, TypeError, ValueError):
            return
        if not math.isfinite(plant_t_s):         # no time: skipped, as an unreadable one (int() would raise)
            return
        origin_ns = stamp_ns - int(round(plant_t_s * 1e9))
        self._origin_records -= 1
        first = self._fault_origin_ns is None
        if first or origin_ns < self._fault_origin_ns:
            self._fault_origin_ns = origin_ns
            if first and self._fault_items is not None:
                self._set_faults(self._fault_items)
            elif self.medium.faults:
                self.medium.faults.set_origin(origin_ns)
        if first or not self._origin_records:
            self.event("fault_origin", t_ns=stamp_ns, origin_s=self._fault_origin_ns / 1e9,
                       final=not self._origin_records)

    def _resolve_names(self) -> tuple[dict, dict]:
        """DBC message name -> ID and node name -> IDs it transmits (loaded once, when needed)."""
        if self._name_to_id is None:
            self._name_to_id, self._node_ids = {}, {}
            try:
                from hil_sim.core.dbc import load_dbc
                for m in load_dbc().messages:
                    self._name_to_id[m.name] = m.frame_id
                    for node in m.senders or ():
                        self._node_ids.setdefault(node, set()).add(m.frame_id)
            except Exception as exc:  # the DBC is optional for numeric targets
                self.log.warning("cannot load the DBC for fault targets: %s", exc)
        return self._name_to_id, self._node_ids

    def _in_loop(self, fn):
        """Run ``fn`` in the server loop (thread-safe entry for other threads); returns its result."""
        t = self._loop_thread
        if t is None or t is threading.current_thread() or not t.is_alive() or self._stop.is_set():
            return fn()
        done, result = threading.Event(), []
        self._calls.append((fn, done, result))
        self._wake()
        if not done.wait(10.0):
            raise BusServerError(f"hilsim bus '{self.channel}' loop did not answer within 10 s")
        ok, value = result[0]
        if not ok:
            raise value
        return value

    def _wake(self) -> None:
        w = self._wake_w
        if w is not None:
            try:
                w.send(b"x")
            except OSError:
                pass

    def set_faults(self, faults) -> None:
        """Replace the active medium faults (list of MediumFault, dicts or FaultSpec-like objects).

        Safe to call from any thread."""
        items = [MediumFault.from_obj(f) for f in faults]
        self._in_loop(lambda: self._set_faults(items))

    def _set_faults(self, items: list[MediumFault]) -> None:
        needs_names = any(isinstance(f.target, str) and not f.target.lower().startswith("0x")
                          and not f.target.isdigit() for f in items)
        names, nodes = self._resolve_names() if needs_names else ({}, {})
        if self._fault_origin_ns is None:        # wall clock, from the vehicle's time 0: not yet
            FaultSet(items, names, nodes)        # refused now if it cannot be applied later
            self._fault_items = items
            self.event("faults_set", faults=[str(f) for f in items], waiting_for="vehicle time 0")
            return
        fs = FaultSet(items, names, nodes, origin_ns=self._fault_origin_ns)
        self._fault_items = items
        self.medium.set_faults(fs)
        self.event("faults_set", faults=[str(f) for f in items])
        self._fault_transitions(self.bus_time_ns())

    def snapshot(self) -> dict:
        """Statistics: bus load, per-ID and per-sender counts, clients and overruns, bus time.

        Safe to call from any thread."""
        return self._in_loop(self._snapshot)

    def _snapshot(self) -> dict:
        t = self.bus_time_ns()
        return {
            "channel": self.channel, "clock": self.clock, "bitrate": self.bitrate, "pace": self.pace,
            "time_s": t / 1e9, "ticks": self.ticks, "wall_s": self.wall_ns() / 1e9,
            "end_s": self.end_s,
            "participants": len(self.vclock),
            "participants_joined": self.vclock.joined,
            "clients": [c.info() for c in self._clients.values() if c.hello],
            "overruns": {c.node: c.overruns for c in self._clients.values() if c.overruns},
            "dropped_clients": list(self._dropped[-100:]),
            "bus": self.stats.snapshot(t),
            "faults": self.medium.faults.counts() if self.medium.faults else
            [{"fault": str(f), "active": False, "frames": 0, "spec": f.to_dict()} for f in self._fault_items or ()],
            "busoff_error_frames": dict(self.medium.faults.error_frames) if self.medium.faults else {},
            "pending_frames": self.medium.pending,
            "medium_dropped": self.medium.dropped,
            "refused_connections": self.refused_connections,
        }
