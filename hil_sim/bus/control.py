"""Control client of a hilsim bus server: statistics, medium faults, shutdown.

A control client is not on the CAN bus: it sends no frames and receives none.
It proves it is the server's own user with the token the server wrote next to
its socket (:mod:`hil_sim.bus.security`); without it the server refuses it.
"""
from __future__ import annotations

import os
import socket
import time

from . import protocol as P
from .client import NoServerError, connect_socket, hello_refusal, no_server_message
from .medium_faults import MediumFault, MediumFaultError
from .paths import socket_path as _socket_path
from .security import SocketSecurityError, read_token


class ControlError(RuntimeError):
    """The server refused a request or cannot be reached (one-line message)."""


class Control:
    """``Control(channel="eawd0", socket_path=None)``: talk to the bus server of a channel."""

    def __init__(self, channel: str = "eawd0", socket_path=None, connect_timeout_s: float = 2.0,
                 timeout_s: float = 10.0) -> None:
        self.channel = channel
        try:
            self.path = _socket_path(channel, socket_path)
        except ValueError as exc:
            raise ControlError(str(exc)) from None
        self.timeout_s = timeout_s
        try:
            s = connect_socket(self.path, connect_timeout_s)
        except SocketSecurityError as exc:
            raise ControlError(str(exc)) from None
        except NoServerError:
            raise ControlError(no_server_message(channel, self.path)) from None
        except OSError as exc:
            raise ControlError(f"cannot connect to hilsim socket {self.path}: {exc.strerror or exc}") from None
        self._sock = s
        self._reader = P.RecordReader()
        s.settimeout(timeout_s)
        hello = {"role": "control", "node": f"control-{os.getpid()}", "pid": os.getpid()}
        token = read_token(self.path)
        if token is not None:
            hello["token"] = token
        try:
            s.sendall(P.pack_json(P.HELLO, hello))
            self.welcome = self._wait(P.WELCOME)
        except (ControlError, OSError) as exc:
            s.close()
            if isinstance(exc, ControlError):
                raise
            raise ControlError(f"hilsim bus server on {self.path}: {exc.strerror or exc}") from None

    def _wait(self, rtype: int):
        while True:
            try:
                chunk = self._sock.recv(1 << 16)
            except socket.timeout:
                raise ControlError(f"hilsim bus server on {self.path} did not answer within "
                                   f"{self.timeout_s:g} s") from None
            if not chunk:
                raise ControlError(f"hilsim bus server on {self.path} closed the connection")
            records = self._reader.feed(chunk)
            if rtype == P.WELCOME:
                refusal = hello_refusal(records)
                if refusal is not None:
                    raise ControlError(f"hilsim bus server on {self.path} refused the connection: {refusal}")
            for t, body in records:
                if t == rtype:
                    return P.unpack_json(body)

    def _request(self, record: bytes) -> dict:
        self._sock.sendall(record)
        reply = self._wait(P.REPLY)
        if not reply.get("ok"):
            raise ControlError(f"hilsim bus server refused the request: {reply.get('error')}")
        return reply

    @property
    def clock_mode(self) -> str:
        return self.welcome["clock"]

    def stats(self) -> dict:
        """Bus load, per-ID and per-sender counts, clients with their overruns, bus time, faults."""
        return self._request(P.pack(P.STATS))["stats"]

    def events(self) -> list[dict]:
        """The last (up to 1000) events the server published on ``/events``."""
        return self._request(P.pack(P.EVENTS))["events"]

    def set_faults(self, faults) -> None:
        """Replace the medium faults (MediumFault, dicts, or FaultSpec-like objects with kind/target/...)."""
        try:
            items = [MediumFault.from_obj(f).to_dict() for f in faults]
        except MediumFaultError as exc:
            raise ControlError(str(exc)) from None
        self._request(P.pack_json(P.FAULTS, items))

    def clear_faults(self) -> None:
        self._request(P.pack_json(P.FAULTS, []))

    def shutdown(self) -> None:
        """Ask the server to stop (it removes its socket)."""
        try:
            self._request(P.pack(P.SHUTDOWN))
        except ControlError:
            pass
        self.close()

    def wait_for_participants(self, n: int, timeout_s: float = 10.0) -> int:
        """Block until ``n`` clocked participants have made their first ``clock_wait``; returns the count."""
        deadline = time.monotonic() + timeout_s
        while True:
            got = self.stats()["participants_joined"]
            if got >= n:
                return got
            if time.monotonic() >= deadline:
                raise ControlError(f"only {got} of {n} clocked participants joined channel "
                                   f"'{self.channel}' within {timeout_s:g} s")
            time.sleep(0.02)

    def close(self) -> None:
        try:
            self._sock.sendall(P.pack(P.BYE))
        except OSError:
            pass
        self._sock.close()

    def __enter__(self) -> "Control":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
