"""The recorder's bus pump: a thread that moves what a monitor bus delivers (frames
and, on hilsim, side-channel records) into a `Recorder`."""
from __future__ import annotations

import os
import threading
import time
from collections import defaultdict
from operator import itemgetter
from pathlib import Path
from typing import Any, Callable

from hil_sim.recording.writer import Recorder


_first = itemgetter(0)


def _default_sender(msg) -> str:
    s = getattr(msg, "sender", None)
    if s:
        return str(s)
    return ""


class RecorderThread(threading.Thread):
    """Pumps a monitor bus (frames and, on hilsim, side-channel records) into a
    Recorder until ``stop_event`` is set, then drains what is still queued.

    The hilsim server keeps lossless queues for monitor clients, so every frame is
    recorded. Counts: ``frames``, ``side`` (per topic); a bus failure stops the
    thread and is kept in ``error`` (the bench reports it)."""

    MAX_FRAMES_PER_ROUND = 256     # then the side records get their turn

    def __init__(self, bus, recorder: Recorder, stop_event: threading.Event | None = None, *,
                 poll_s: float = 0.01, drain_s: float = 2.0,
                 sender_of: Callable[[Any], str] | None = None, name: str = "recorder"):
        super().__init__(name=name, daemon=True)
        self.bus = bus
        self.recorder = recorder
        self.stop_event = stop_event or threading.Event()
        self.poll_s = poll_s
        self.drain_s = drain_s
        self.sender_of = sender_of or _default_sender
        self.frames = 0
        self.side: dict[str, int] = defaultdict(int)
        self.on_side = None          # optional callback(topic, t_s, payload), e.g. the supervisor
        self.sim_time_s = 0.0        # latest bus time seen (frames and side records): progress
        self.error: BaseException | None = None
        self._last_data = time.monotonic()
        # with the record's JSON as sent, where the bus gives it (hilsim): the recorder may write it as is
        self._recv_side = getattr(bus, "recv_side_json", None) or getattr(bus, "recv_side", None)

    def _pump(self, timeout: float) -> bool:
        """One round: the frames already queued (waiting up to ``timeout`` for the first;
        at most ``MAX_FRAMES_PER_ROUND``), then all queued side records. True when
        anything was recorded. (Each empty ``recv`` asks the socket again; taking the
        queued frames in a row asks once per round, not once per frame.)"""
        frames_before = self.frames            # take_frame's, while the bus reads
        write_frame, sender_of = self.recorder.write_frame, self.sender_of
        msg = self.bus.recv(timeout=timeout)
        got = self.frames != frames_before
        n = 0
        while msg is not None:
            write_frame(msg, sender_of(msg))
            self.frames += 1
            if msg.timestamp and msg.timestamp > self.sim_time_s:
                self.sim_time_s = float(msg.timestamp)
            got = True
            n += 1
            if n >= self.MAX_FRAMES_PER_ROUND:
                break
            msg = self.bus.recv(timeout=0.0)
        if self._recv_side is not None:
            while True:
                rec = self._recv_side(0.0)
                if rec is None:
                    break
                topic, t_s, payload, *sent = rec            # recv_side_json: the JSON as sent too
                self.recorder.write_side(topic, t_s, payload, sent_json=sent[0] if sent else None)
                self.side[topic] += 1
                if self.on_side is not None:
                    self.on_side(topic, t_s, payload)
                if t_s is not None and t_s > self.sim_time_s:
                    self.sim_time_s = float(t_s)
                got = True
        if got:
            self._last_data = time.monotonic()
        return got

    def take_frame(self, t_s: float, can_id: int, extended: bool, remote: bool, error: bool, fd: bool,
                   dlc: int, data: bytes, sender: str) -> None:
        """A frame's fields straight from an in-process bus (``bus.set_frame_sink``): recorded
        as `_pump` records a received message (the default ``sender_of``: its sender)."""
        self.recorder.write_fields(t_s, can_id, extended, remote, error, fd, dlc, data, sender)
        self.frames += 1
        if t_s and t_s > self.sim_time_s:
            self.sim_time_s = float(t_s)

    def take_frames(self, frames: list) -> None:
        """`take_frame` of each frame's fields in ``frames``, in order (``bus.set_frame_sink(...,
        many=True)``): under one look at the lock and the flush clock (`Recorder.write_fields_many`)."""
        self.recorder.write_fields_many(frames)
        self.frames += len(frames)
        t_s = max(map(_first, frames))
        if t_s and t_s > self.sim_time_s:
            self.sim_time_s = float(t_s)

    def drain(self, timeout_s: float = 0.5, quiet_s: float = 0.05) -> bool:
        """Wait (in the caller) until the pump has had nothing to record for ``quiet_s``,
        i.e. what the bus had queued is in the recorder; at most ``timeout_s``. True when
        drained. The thread keeps running."""
        deadline = time.monotonic() + timeout_s
        while self.is_alive():
            now = time.monotonic()
            if now - self._last_data >= quiet_s:
                return True
            if now >= deadline:
                return False
            time.sleep(min(quiet_s / 2, 0.01))
        return True

    def run(self) -> None:
        prof_dir = os.environ.get("HILSIM_PROFILE_DIR")    # developer aid, as for the children
        if not prof_dir:
            self._run()
            return
        import cProfile

        prof = cProfile.Profile()
        try:
            prof.runcall(self._run)
        finally:
            Path(prof_dir).mkdir(parents=True, exist_ok=True)
            prof.dump_stats(str(Path(prof_dir) / f"{self.name}.prof"))

    def _run(self) -> None:
        try:
            while not self.stop_event.is_set():
                # drain everything queued without waiting, then wait a little
                while self._pump(0.0) and not self.stop_event.is_set():
                    pass
                if not self.stop_event.is_set() and not self._pump(self.poll_s):
                    self.recorder.maybe_flush()
            deadline = time.monotonic() + self.drain_s
            while time.monotonic() < deadline and self._pump(0.0):
                pass
        except Exception as exc:  # noqa: BLE001 - reported by the owner
            self.error = exc
        finally:
            try:
                self.recorder.flush()
            except Exception:  # noqa: BLE001
                pass

    def stop(self, timeout: float | None = 5.0) -> None:
        self.stop_event.set()
        self.join(timeout)

    @property
    def counts(self) -> dict:
        return {"frames": self.frames, "side": dict(self.side), "sim_time_s": self.sim_time_s,
                "error": None if self.error is None else f"{type(self.error).__name__}: {self.error}"}
