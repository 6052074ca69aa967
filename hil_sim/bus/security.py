"""Who may use a hilsim bus socket: the folder and file checks, peer credentials, the control token.

The socket folder must be a real folder (not a symlink), owned by the user, and
not writable by group or others; a folder the server creates gets mode 0700
(0750 with ``allow_group``). The socket file is checked the same way (a socket,
not a symlink, owned by the user) before a client connects and before the
server removes a stale one. Anything else is refused with one line
(:class:`SocketSecurityError`) and never used.

On every connection the server reads the peer's credentials (``SO_PEERCRED``)
and accepts only its own user, or members of the named ``allow_group``.

Control token: the server writes 32 random bytes (hex) next to its socket,
``<channel>.token``, mode 0600. A client that can read it (the same user: the
bench's children, ``hil-sim inject``, the recorder) sends it in HELLO; the
server grants control (SHUTDOWN, faults, the ``/events`` and ``/faults``
topics) only to a connection that presented it.
"""
from __future__ import annotations

import grp
import hmac
import os
import pwd
import secrets
import socket
import stat
import struct
from pathlib import Path

TOKEN_SUFFIX = ".token"
TOKEN_BYTES = 32
_UCRED = struct.Struct("3i")          # struct ucred: pid, uid, gid


class SocketSecurityError(ValueError):
    """A socket folder or file that is not safe to use (the message is one line)."""


def _owner_ok(uid: int, trusted_uid: int | None) -> bool:
    return uid == os.geteuid() or (trusted_uid is not None and uid == trusted_uid)


def trusted_owner() -> int | None:
    """``$HILSIM_SOCKET_OWNER`` (a user name or uid): the other user whose bus a group member
    may join (see ``allow_group``); None when unset."""
    raw = os.environ.get("HILSIM_SOCKET_OWNER", "").strip()
    if not raw:
        return None
    if raw.isdigit():
        return int(raw)
    try:
        return pwd.getpwnam(raw).pw_uid
    except KeyError:
        raise SocketSecurityError(f"HILSIM_SOCKET_OWNER={raw!r}: no such user") from None


def check_dir(folder: Path, *, create: bool = False, group: str | None = None) -> Path:
    """``folder`` if it is safe for sockets; creates it (0700, or 0750 for ``group``) when
    ``create`` and missing. Raises SocketSecurityError (unsafe) or FileNotFoundError (missing)."""
    folder = Path(folder)
    if create:
        try:
            os.makedirs(folder.parent, mode=0o700, exist_ok=True)
            os.mkdir(folder, 0o750 if group else 0o700)
            if group:
                os.chown(folder, -1, group_id(group))
                os.chmod(folder, 0o750)
        except FileExistsError:
            pass
        except OSError as exc:
            raise SocketSecurityError(f"cannot create the hilsim socket folder {folder}: "
                                      f"{exc.strerror or exc}") from None
    try:
        st = os.lstat(folder)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise SocketSecurityError(f"hilsim socket folder {folder}: {exc.strerror or exc}") from None
    where = f"hilsim socket folder {folder}"
    if stat.S_ISLNK(st.st_mode):
        raise SocketSecurityError(f"{where} is a symbolic link: refused (remove it or set HILSIM_SOCKET_DIR)")
    if not stat.S_ISDIR(st.st_mode):
        raise SocketSecurityError(f"{where} is not a folder: refused")
    if not _owner_ok(st.st_uid, None if create else trusted_owner()):
        raise SocketSecurityError(f"{where} is owned by uid {st.st_uid}, not by you (uid {os.geteuid()}): "
                                  "refused")
    if st.st_mode & 0o022:
        raise SocketSecurityError(f"{where} is writable by group or others (mode {st.st_mode & 0o777:o}): "
                                  "refused; chmod go-w it or remove it")
    return folder


def check_socket_file(path: Path, *, server: bool = False) -> bool:
    """Whether ``path`` exists as a safe socket (a socket, no symlink, owned by the user);
    False when it does not exist. Raises SocketSecurityError for anything unsafe."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return False
    except OSError as exc:
        raise SocketSecurityError(f"hilsim socket {path}: {exc.strerror or exc}") from None
    if stat.S_ISLNK(st.st_mode):
        raise SocketSecurityError(f"hilsim socket {path} is a symbolic link: refused")
    if not stat.S_ISSOCK(st.st_mode):
        raise SocketSecurityError(f"hilsim socket {path} is not a socket: refused")
    if not _owner_ok(st.st_uid, None if server else trusted_owner()):
        raise SocketSecurityError(f"hilsim socket {path} is owned by uid {st.st_uid}, not by you "
                                  f"(uid {os.geteuid()}): refused")
    return True


def group_id(name: str) -> int:
    try:
        return grp.getgrnam(name).gr_gid
    except KeyError:
        raise SocketSecurityError(f"allow_group {name!r}: no such group") from None


def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """``(pid, uid, gid)`` of the process at the other end of a Unix socket (SO_PEERCRED)."""
    return _UCRED.unpack(sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size))


def peer_allowed(uid: int, gid: int, group_gid: int | None) -> bool:
    """The server's own user always; with ``group_gid``, also a peer whose effective group is it
    or whose user is a member of it."""
    if uid == os.geteuid():
        return True
    if group_gid is None:
        return False
    if gid == group_gid:
        return True
    try:
        user = pwd.getpwuid(uid)
        return group_gid in os.getgrouplist(user.pw_name, user.pw_gid)
    except (KeyError, OSError):
        return False


def token_path(sock_path: Path) -> Path:
    name = sock_path.name
    stem = name[:-5] if name.endswith(".sock") else name
    return sock_path.with_name(stem + TOKEN_SUFFIX)


def write_token(sock_path: Path) -> str:
    """Create a fresh token file (0600, never through a symlink) next to the socket; returns it."""
    token = secrets.token_hex(TOKEN_BYTES)
    path = token_path(sock_path)
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, token.encode())
    finally:
        os.close(fd)
    return token


def read_token(sock_path: Path) -> str | None:
    """The server's token if this user can read it and it is safe (a regular file owned by the
    user, mode 0600 or stricter); None otherwise (the client then has no control rights)."""
    try:
        fd = os.open(token_path(sock_path), os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_uid != os.geteuid() or st.st_mode & 0o077:
            return None
        raw = os.read(fd, 4 * TOKEN_BYTES)
    finally:
        os.close(fd)
    try:
        token = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        return None
    return token if len(token) == 2 * TOKEN_BYTES else None


def remove_token(sock_path: Path, token: str) -> None:
    """Remove the token file if it is still ours (a later server may have replaced it)."""
    if read_token(sock_path) == token:
        try:
            os.unlink(token_path(sock_path))
        except FileNotFoundError:
            pass


def token_matches(expected: str | None, given) -> bool:
    return bool(expected) and isinstance(given, str) and hmac.compare_digest(expected, given)
