"""A client of a running loop's operator socket (pneuctl.operator.server): JSON lines with ids.

    with Client.connect(find_socket(socket=None, config="config/rig.yaml")) as c:
        reply = c.request("set torque 0.3")      # {"id": 1, "ok": True, "cycle": ..., "message": ...}
        status = c.request("status")["status"]

Every way of not reaching a loop is an `Unreachable` with one line: no socket (no loop is
running), a stale socket (nobody listens), a socket that belongs to another user, access
refused by the loop's credential check, a loop that closed the connection, and a reply that is
not what a loop sends (pneuctl.operator.replies). A request the loop answered with a refusal
is `Refused` (`status`, `command`), its reason in one line.
"""

from __future__ import annotations

import errno
import itertools
import json
import os
import pwd
import socket
from pathlib import Path
from typing import Any

from pneuctl.operator import replies
from pneuctl.operator.endpoint import runtime_dir, socket_path

MAX_REPLY = 1 << 20  # bytes of one reply line (a status with events is ~3 KB)
MAX_OTHERS = 1000  # lines with another request's id read while waiting for ours


class Unreachable(Exception):
    """No loop to talk to, or the loop refused this client: one line."""


class Refused(Exception):
    """The loop answered the request with a refusal: its reason, one line."""


def find_socket(socket: str | None = None, config: str | None = None) -> Path:
    """--socket PATH, else the socket of --config FILE, else the only socket in the default
    directory. Raises Unreachable or hal.configfile.ConfigError (a bad config) in one line."""
    if socket:
        return Path(socket)
    if config:
        from pneuctl.config import load_config

        return socket_path(load_config(config), config)
    d = runtime_dir()
    found = sorted(d.glob("*.sock")) if d.is_dir() else []
    if not found:
        raise Unreachable(f"no loop is running (no operator socket in {d}); give --socket PATH or --config FILE")
    if len(found) > 1:
        raise Unreachable(f"several operator sockets in {d} ({', '.join(p.name for p in found[:5])}); "
                          f"give --socket PATH or --config FILE")
    return found[0]


class Client:
    def __init__(self, sock: socket.socket, path: Path):
        self.sock = sock
        self.path = path
        self.where = _shown(path)  # the path as messages show it
        self._buf = bytearray()
        self._ids = itertools.count(1)

    @classmethod
    def connect(cls, path: str | Path, timeout: float = 5.0) -> Client:
        path = Path(path)
        where = _shown(path)
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(timeout)
        try:
            s.connect(os.fspath(path))
        except FileNotFoundError:
            s.close()
            raise Unreachable(f"no loop is running at {where} (no socket there)") from None
        except ConnectionRefusedError:
            s.close()
            what = _not_a_socket(path)
            if what:
                raise Unreachable(f"{where}: {what}, not a loop's operator socket") from None
            raise Unreachable(f"no loop is running at {where} (a stale socket: nobody listens on it)") from None
        except PermissionError:
            s.close()
            raise Unreachable(_someone_elses(path)) from None
        except (OSError, ValueError) as e:  # ValueError: a NUL in the path
            s.close()
            if getattr(e, "errno", None) in (errno.ENOTSOCK, errno.ECONNREFUSED):
                raise Unreachable(f"{where}: not a loop's operator socket") from None
            raise Unreachable(f"{where}: cannot connect ({getattr(e, 'strerror', None) or e})") from None
        return cls(s, path)

    def request(self, command: str, **extra: Any) -> dict:
        """Send one request and return its reply (a dict with ok, and message/error/status)."""
        rid = next(self._ids)
        msg = {"id": rid, "command": command}
        msg.update(extra)
        try:
            self.sock.sendall((json.dumps(msg) + "\n").encode())
        except (BrokenPipeError, ConnectionResetError):
            # closed before we spoke: a refused peer is told why at the door, read that first
            reply = self._line()
            raise Unreachable(f"{self.where}: {self._checked(replies.refusal, reply)}") from None
        except TimeoutError:
            raise Unreachable(f"{self.where}: the loop does not read its socket (timed out)") from None
        for _ in range(MAX_OTHERS):
            reply = self._line()
            if reply.get("id") == rid:
                return reply
            if reply.get("id") is None and reply.get("ok") is not True:  # the connection's own refusal
                raise Unreachable(f"{self.where}: {self._checked(replies.refusal, reply)}")
        raise Unreachable(f"{self.where}: {MAX_OTHERS} replies to other requests and none to this one; not a loop's "
                          f"operator socket")

    def status(self, events: bool = True) -> dict:
        """The loop's status, checked (pneuctl.operator.replies.status); Refused or Unreachable."""
        r = self.request("status", events=events)
        if r.get("ok") is not True:
            raise Refused(self._checked(replies.refusal, r))
        return self._checked(replies.status, r)

    def command(self, text: str) -> dict:
        """Send a command; its reply, checked (ok, cycle, message or error)."""
        return self._checked(replies.command, self.request(text))

    def _checked(self, check, reply: dict):
        try:
            return check(reply)
        except replies.BadReply as e:
            raise Unreachable(f"{self.where}: not a loop's reply: {e}") from None

    def _line(self) -> dict:
        while True:
            i = self._buf.find(b"\n")
            if i >= 0:
                line = bytes(self._buf[:i])
                del self._buf[:i + 1]
                try:
                    out = json.loads(line)
                except (ValueError, RecursionError):  # RecursionError: nested deeper than Python parses
                    raise Unreachable(f"{self.where}: not a loop's operator socket (a reply that is not "
                                      f"JSON)") from None
                if not isinstance(out, dict):
                    raise Unreachable(f"{self.where}: not a loop's operator socket (a reply that is not an object)")
                return out
            if len(self._buf) > MAX_REPLY:
                raise Unreachable(f"{self.where}: a reply longer than {MAX_REPLY} bytes")
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                raise Unreachable(f"{self.where}: the loop did not answer in time") from None
            except (ConnectionResetError, BrokenPipeError):
                data = b""
            if not data:
                raise Unreachable(self._closed_why())
            self._buf += data

    def _closed_why(self) -> str:
        return f"{self.where}: the loop closed the connection (it stopped, or refused this client)"

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _shown(path: Path) -> str:
    """A path for a message: control characters escaped, cut to 120 characters."""
    return replies.printable(os.fspath(path), 120)


def _not_a_socket(path: Path) -> str | None:
    """What the path names when it is no socket (connect says only "refused" then)."""
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISSOCK(mode):
        return None
    return ("a regular file" if stat.S_ISREG(mode) else "a named pipe (FIFO)" if stat.S_ISFIFO(mode) else
            "a character device" if stat.S_ISCHR(mode) else "a block device" if stat.S_ISBLK(mode) else
            "a directory" if stat.S_ISDIR(mode) else "not a socket")


def _someone_elses(path: Path) -> str:
    """Permission denied on connect: whose socket (or directory) it is."""
    me = os.geteuid()
    for p in (path, path.parent):
        try:
            st = os.stat(p)
        except OSError:
            continue
        if st.st_uid != me:
            return (f"{path}: the socket is {_user(st.st_uid)}'s and this user ({_user(me)}) may not reach it "
                    f"(the loop's config can give a group access: operator.group, observe_gids, command_gids)")
    return f"{path}: permission denied"


def _user(uid: int) -> str:
    try:
        return f"{pwd.getpwuid(uid).pw_name} (uid {uid})"
    except KeyError:
        return f"uid {uid}"
