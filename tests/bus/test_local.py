"""In-process links (hil_sim/bus/local.py) are admitted and checked as sockets are: the process's
own credentials pass the peer check and the client limit, HELLO roles and the control token
apply, and the record limits drop a link that breaks them (no bypass of the bus hardening)."""
from __future__ import annotations

import os

from hil_sim.bus import protocol as P
from hil_sim.bus.local import LocalServer, LocalSocket


def _replies(link: LocalSocket) -> list:
    reader = P.RecordReader(strict=False, limits=P.ANY_LIMITS)
    records = reader.feed(b"".join(link.inbox))
    link.inbox = []
    return records


def test_in_process_links_pass_admission_roles_token_and_record_limits(sockdir):
    srv = LocalServer(channel="tloc", name_to_id={}, max_clients=3).start_thread()
    try:
        def probe() -> dict:
            out = {}
            good = LocalSocket(srv)
            out["cred"] = (good.peer.uid, good.peer.pid)
            good.sendall(P.pack_json(P.HELLO, {"node": "n1"}))
            out["welcome"] = [t for t, _ in _replies(good)]
            out["good_alive"] = good.peer.cid in srv._clients

            big = LocalSocket(srv)                      # a FRAME header over the FRAME limit
            big.sendall(P.pack_json(P.HELLO, {"node": "n2"}))
            big.sendall(P.HEADER.pack(1000, P.FRAME))
            out["big_alive"] = big.peer.cid in srv._clients

            ctl = LocalSocket(srv)                      # control role without the token
            ctl.sendall(P.pack_json(P.HELLO, {"role": "control"}))
            out["ctl_reply"] = [P.unpack_json(b) for t, b in _replies(ctl) if t == P.REPLY]
            out["ctl_alive"] = ctl.peer.cid in srv._clients

            LocalSocket(srv)
            LocalSocket(srv)                            # good + these two: max_clients
            try:
                LocalSocket(srv)
                out["fourth"] = "admitted"
            except ConnectionRefusedError:
                out["fourth"] = "refused"
            return out

        out = srv._in_loop(probe)
    finally:
        srv.stop()
    assert out["cred"] == (os.geteuid(), os.getpid())
    assert P.WELCOME in out["welcome"] and out["good_alive"]
    assert not out["big_alive"]
    assert not out["ctl_alive"] and out["ctl_reply"] and out["ctl_reply"][0]["ok"] is False
    assert "token" in out["ctl_reply"][0]["error"]
    assert out["fourth"] == "refused"
    assert srv.refused_connections == 1
    reasons = " ".join(d["reason"] for d in srv._dropped)
    assert "protocol error" in reasons and "refused" in reasons
