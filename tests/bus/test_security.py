"""Issue 16 items 1-2: the socket folder and file, peer credentials, roles and the control token.

The tests run as root, which bypasses permission checks: ownership by another user is simulated
with chown (the checks look at owner and mode explicitly, never at access rights)."""
from __future__ import annotations

import json
import os
import shutil
import socket
import stat
import tempfile
from pathlib import Path

import can
import pytest

from hil_sim.bus import protocol as P
from hil_sim.bus.client import HilSimBus
from hil_sim.bus.control import Control, ControlError
from hil_sim.bus.security import read_token, token_path
from hil_sim.bus.server import BusSecurityError, BusServer

from .test_client_server import wait_until

OTHER_UID = 54321


@pytest.fixture
def root_tmp():
    d = Path(tempfile.mkdtemp(prefix="hsec", dir="/tmp"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _one_line(exc) -> str:
    msg = str(exc)
    assert msg and "\n" not in msg
    return msg


def raw_hello(path: Path, hello: dict, extra: bytes = b"") -> tuple[list, bool]:
    """Connect with a raw socket, send HELLO (+ extra), return (records received, closed)."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5.0)
    s.connect(str(path))
    reader, records, closed = P.RecordReader(), [], False
    try:
        s.sendall(P.pack_json(P.HELLO, hello) + extra)
    except (BrokenPipeError, ConnectionResetError):     # refused on its header, mid-send
        s.close()
        return records, True
    try:
        while True:
            try:
                chunk = s.recv(65536)
            except ConnectionResetError:
                chunk = b""
            if not chunk:
                closed = True
                break
            records += reader.feed(chunk)
            if any(t == P.REPLY for t, _ in records) or (not extra and any(t == P.WELCOME for t, _ in records)):
                s.settimeout(0.5)
    except socket.timeout:
        pass
    finally:
        s.close()
    return records, closed


# ---------------------------------------------------------------- the folder
def test_server_creates_the_folder_0700_and_the_socket_and_token_0600(root_tmp, monkeypatch):
    folder = root_tmp / "new" / "sock"
    monkeypatch.setenv("HILSIM_SOCKET_DIR", str(folder))
    with BusServer(channel="sec", name_to_id={}) as server:
        assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700
        assert stat.S_IMODE(os.stat(server.path).st_mode) == 0o600
        assert server.path == folder / "sec.sock"           # $HILSIM_SOCKET_DIR/<channel>.sock
        tok = token_path(server.path)
        assert stat.S_IMODE(os.stat(tok).st_mode) == 0o600
        assert read_token(server.path) == server._token
    assert not server.path.exists() and not tok.exists()


@pytest.mark.parametrize("case", ["symlink", "other-owner", "group-writable", "world-writable"])
def test_unsafe_folder_is_refused_by_server_and_clients_with_one_line(root_tmp, monkeypatch, case):
    real = root_tmp / "real"
    real.mkdir(mode=0o700)
    folder = root_tmp / "sock"
    if case == "symlink":
        folder.symlink_to(real)
    else:
        folder.mkdir(mode=0o700)
        if case == "other-owner":
            os.chown(folder, OTHER_UID, OTHER_UID)
        else:
            os.chmod(folder, 0o770 if case == "group-writable" else 0o777)
    monkeypatch.setenv("HILSIM_SOCKET_DIR", str(folder))
    with pytest.raises(BusSecurityError) as ei:
        BusServer(channel="sec", name_to_id={}).serve_forever()
    msg = _one_line(ei.value)
    assert "refused" in msg and str(folder) in msg
    assert list(real.iterdir()) == [] and (case == "symlink" or list(folder.iterdir()) == [])
    # the victim's clients refuse it too, at once (no retry until the connect timeout)
    with pytest.raises(can.CanInitializationError) as ei:
        HilSimBus("sec", connect_timeout_s=30)
    assert "refused" in _one_line(ei.value)
    with pytest.raises(ControlError) as ei:
        Control("sec", connect_timeout_s=30)
    assert "refused" in _one_line(ei.value)


def test_symlinked_folder_does_not_reach_the_attackers_server(root_tmp, monkeypatch):
    """The attacker's server listens in their folder; the victim's folder is a link to it."""
    attacker = root_tmp / "attacker"
    attacker.mkdir(mode=0o700)
    server = BusServer(channel="sec", socket_path=attacker / "sec.sock", name_to_id={}).start_thread()
    try:
        (root_tmp / "victim").symlink_to(attacker)
        monkeypatch.setenv("HILSIM_SOCKET_DIR", str(root_tmp / "victim"))
        with pytest.raises(can.CanInitializationError, match="symbolic link"):
            HilSimBus("sec", node="VICTIM")
        assert server.snapshot()["clients"] == []
    finally:
        server.stop()


def test_unsafe_socket_files_are_refused(root_tmp, monkeypatch):
    monkeypatch.setenv("HILSIM_SOCKET_DIR", str(root_tmp))
    os.chmod(root_tmp, 0o700)
    other = root_tmp / "elsewhere"
    other.mkdir(mode=0o700)
    server = BusServer(channel="real", socket_path=other / "real.sock", name_to_id={}).start_thread()
    try:
        link = root_tmp / "sec.sock"
        link.symlink_to(other / "real.sock")
        with pytest.raises(can.CanInitializationError, match="symbolic link"):
            HilSimBus("sec")
        with pytest.raises(BusSecurityError, match="symbolic link"):   # never unlinked nor followed
            BusServer(channel="sec", name_to_id={}).serve_forever()
        assert link.is_symlink()
        link.unlink()
        plain = root_tmp / "sec.sock"
        plain.write_text("not a socket")
        with pytest.raises(BusSecurityError, match="not a socket"):
            BusServer(channel="sec", name_to_id={}).serve_forever()
        assert plain.read_text() == "not a socket"
        plain.unlink()
    finally:
        server.stop()
    with BusServer(channel="sec", name_to_id={}) as srv:
        os.chown(srv.path, OTHER_UID, OTHER_UID)            # a socket of another user
        with pytest.raises(can.CanInitializationError, match="owned by uid"):
            HilSimBus("sec")
        with pytest.raises(ControlError, match="owned by uid"):
            Control("sec")
        os.chown(srv.path, os.getuid(), os.getgid())


# ---------------------------------------------------------------- peer credentials
def _as_user(path: Path, node: str, role: str, uid: int, gid: int) -> dict:
    """Connect as another user (a forked child that drops to ``uid``/``gid``) and say HELLO;
    returns whether a WELCOME came back and how many bytes did."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                                     # child: raw socket code only, then _exit
        result = {"welcome": False, "bytes": 0}
        try:
            os.setgroups([])
            os.setgid(gid)
            os.setuid(uid)
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(3)
            s.connect(str(path))
            s.sendall(P.pack_json(P.HELLO, {"node": node, "role": role}))
            got = b""
            try:
                while b'"channel"' not in got:
                    c = s.recv(65536)
                    if not c:
                        break
                    got += c
            except socket.timeout:
                pass
            result = {"welcome": b'"channel"' in got, "bytes": len(got)}
        except (ConnectionResetError, BrokenPipeError):
            pass                                     # refused: the server closed the connection
        except BaseException as exc:  # noqa: BLE001 - reported to the parent
            result["error"] = repr(exc)
        os.write(w, json.dumps(result).encode())
        os._exit(0)
    os.close(w)
    data = b""
    while chunk := os.read(r, 4096):
        data += chunk
    os.close(r)
    os.waitpid(pid, 0)
    out = json.loads(data)
    assert "error" not in out, out
    return out


def _shared_folder(root_tmp: Path) -> Path:
    os.chmod(root_tmp, 0o755)
    folder = root_tmp / "shared"
    folder.mkdir()
    os.chmod(folder, 0o755)                 # reachable by the other uid (not writable: allowed)
    return folder


def test_peer_of_another_uid_is_refused(root_tmp):
    folder = _shared_folder(root_tmp)
    with BusServer(channel="sec", socket_path=folder / "sec.sock", name_to_id={}) as server:
        os.chmod(server.path, 0o666)        # the kernel would let it connect; SO_PEERCRED does not
        got = _as_user(server.path, "INTRUDER", "participant", OTHER_UID, OTHER_UID)
        assert not got["welcome"] and got["bytes"] == 0
        assert server.refused_connections == 1
        assert server.snapshot()["clients"] == []


def test_allowed_group_may_join_but_gets_no_control(root_tmp):
    import grp

    group = grp.getgrgid(65534) if any(g.gr_gid == 65534 for g in grp.getgrall()) else grp.getgrall()[-1]
    folder = _shared_folder(root_tmp)
    with BusServer(channel="sec", socket_path=folder / "sec.sock", name_to_id={},
                   allow_group=group.gr_name) as server:
        assert stat.S_IMODE(os.stat(server.path).st_mode) == 0o660
        assert os.stat(server.path).st_gid == group.gr_gid
        os.chmod(server.path, 0o666)
        got = _as_user(server.path, "MEMBER", "participant", OTHER_UID, group.gr_gid)
        assert got["welcome"]
        got = _as_user(server.path, "MEMBER2", "control", OTHER_UID, group.gr_gid)
        assert not got["welcome"]          # no token: refused as control
        got = _as_user(server.path, "OUTSIDER", "participant", OTHER_UID + 1, OTHER_UID + 1)
        assert not got["welcome"]
        assert server.refused_connections == 1


# ---------------------------------------------------------------- roles and the token
def test_control_needs_the_token(make_server):
    server = make_server()
    records, closed = raw_hello(server.path, {"role": "control", "node": "evil"})
    assert closed and [t for t, _ in records] == [P.REPLY]
    assert "token" in P.unpack_json(records[0][1])["error"]
    records, closed = raw_hello(server.path, {"role": "control", "node": "x", "token": "0" * 64})
    assert closed and [t for t, _ in records] == [P.REPLY]
    with Control("tbus") as ctl:                      # the user's own control client reads the token
        assert ctl.welcome["control"] is True and ctl.welcome["role"] == "control"
        ctl.stats()


def test_without_the_token_no_shutdown_faults_events_or_truth(make_server):
    server = make_server(bitrate=0)
    rec = HilSimBus("tbus", node="REC", monitor=True, lossless=True)
    try:
        hostile = [
            P.pack(P.SHUTDOWN),
            P.pack_json(P.FAULTS, [{"kind": "drop", "target": 0x100}]),
            P.pack_side("/events", -1, {"source": "VCU", "kind": "dtc", "code": "U0100"}),
            P.pack_side("/plant/truth", -1, {"beta": 9.9}),
        ]
        for rec_bytes in hostile:
            records, closed = raw_hello(server.path, {"node": "HOSTILE", "role": "participant"}, rec_bytes)
            assert closed, P.TYPE_NAMES[rec_bytes[4]]
        wait_until(lambda: len([d for d in server.snapshot()["dropped_clients"] if d["node"] == "HOSTILE"]) == 4)
        reasons = [d["reason"] for d in server.snapshot()["dropped_clients"] if d["node"] == "HOSTILE"]
        assert "control only" in reasons[0] and "control only" in reasons[1]
        assert "token" in reasons[2] and "token" in reasons[3]
        assert server.snapshot()["faults"] == [] and not server._stop.is_set()
        # the same user's own participant has the token: /events passes, /plant/truth only from PLANT
        vcu = HilSimBus("tbus", node="VCU")
        vcu.publish_side("/events", {"kind": "dtc", "node": "VCU"})
        vcu.publish_side("/plant/truth", {"beta": 1.0})      # not the plant: dropped
        plant = HilSimBus("tbus", node="PLANT")
        plant.publish_side("/plant/truth", {"beta": 0.1})
        got = []
        while (item := rec.recv_side(1.0)) is not None:
            if item[2].get("source") != "bus":
                got.append((item[0], item[2]))
        assert got == [("/events", {"kind": "dtc", "node": "VCU"}), ("/plant/truth", {"beta": 0.1})]
        assert any("comes only from the plant" in d["reason"] for d in server.snapshot()["dropped_clients"])
        plant.shutdown()
        vcu.shutdown()
    finally:
        rec.shutdown()


def test_node_names_are_unique_bounded_and_pruned(make_server):
    server = make_server(bitrate=0)
    a = HilSimBus("tbus", node="VCU")
    with pytest.raises(can.CanInitializationError) as ei:
        HilSimBus("tbus", node="VCU")
    assert "in use" in _one_line(ei.value)
    for bad in ("x" * (P.MAX_NODE_NAME + 1), "a\nb", " lead", ""):
        records, closed = raw_hello(server.path, {"node": bad if bad else 5})
        assert closed and not any(t == P.WELCOME for t, _ in records), repr(bad)
    records, closed = raw_hello(server.path, {"node": "N" * (1 << 20)})      # 1 MiB name: header refused
    assert closed and records == []
    base = len(server._nodes)
    for i in range(40):
        b = HilSimBus("tbus", node=f"n{i}")
        b.shutdown()
    wait_until(lambda: len(server._nodes) == base and "n39" not in server._names)
    late = HilSimBus("tbus", node="LATE")
    assert set(late._nodes.values()) <= {"babble", "VCU", "LATE"}
    a.shutdown()
    wait_until(lambda: "VCU" not in server._names)
    again = HilSimBus("tbus", node="VCU")            # free again once its holder left
    two = HilSimBus("tbus")
    three = HilSimBus("tbus")                        # unnamed clients of one process get distinct names
    assert two.node != three.node and two.node.startswith(f"client-{os.getpid()}")
    for b in (again, two, three, late):
        b.shutdown()
