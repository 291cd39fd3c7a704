"""Where the operator socket is and who owns it: what the loop that claims it and the clients
that look for it share.

    path       `operator.socket`, else $XDG_RUNTIME_DIR/pneuctl/NAME.sock (NAME: the config's
               `name`, else the config file's stem), else /run/pneuctl-UID/NAME.sock when /run
               is writable (root), else TMPDIR/pneuctl-UID/NAME.sock. A client finds the same
               path from the same config (`--config`), or is given it (`--socket`).
    claim      before the loop starts: the directory is created owner-only (0700; 0710 with
               `operator.group`) or, if it exists, must be ours and not writable by anyone
               else; a lock file beside the socket (flock, dies with the process) makes a
               second loop refuse to start, naming the first one's pid; a socket that is
               still answering is never taken; a stale one (nobody listening) is replaced.
               The socket is bound inside the private directory and chmod 0600 (0660 with a
               group) before anyone can reach it.

Who may use it once it is claimed is the server's to judge (pneuctl.operator.server.access).
"""

from __future__ import annotations

import errno
import fcntl
import grp
import os
import re
import socket
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path

from hal.configfile import ConfigError

MAX_PATH = 107  # bytes of a Unix socket path (sun_path is 108, with the terminating NUL)


def socket_path(cfg, config_file: str | Path | None = None) -> Path:
    """The operator socket of a config (see the module docstring)."""
    op = cfg.operator
    if op.socket:
        return Path(os.path.expanduser(op.socket))
    name = cfg.name or (Path(config_file).stem if config_file else "") or "pneuctl"
    name = re.sub(r"[^A-Za-z0-9._-]", "_", name)[:64]
    return runtime_dir() / f"{name}.sock"


def runtime_dir() -> Path:
    uid = os.geteuid()
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg and os.path.isdir(xdg):
        try:
            st = os.stat(xdg)
            if st.st_uid == uid and not st.st_mode & 0o077:
                return Path(xdg) / "pneuctl"
        except OSError:
            pass
    if os.access("/run", os.W_OK):
        return Path(f"/run/pneuctl-{uid}")
    return Path(tempfile.gettempdir()) / f"pneuctl-{uid}"


def group_id(group: int | str | None) -> int | None:
    if group is None:
        return None
    if isinstance(group, int):
        return group
    try:
        return grp.getgrnam(group).gr_gid
    except KeyError:
        raise ConfigError(f"operator.group: no group named {group[:40]!r} on this machine") from None


@dataclass
class Claim:
    """The socket a loop holds: bound and listening, and the lock that keeps it ours."""

    path: Path
    sock: socket.socket
    lock_fd: int
    replaced_stale: bool

    def release(self) -> None:
        """Close and remove the socket, then drop the lock (the order: a second loop that gets the
        lock finds no socket of ours left)."""
        try:
            self.sock.close()
        finally:
            try:
                os.unlink(self.path)
            except OSError:
                pass
            try:
                os.close(self.lock_fd)  # releases the flock
            except OSError:
                pass


def claim(path: Path, group: int | str | None = None, backlog: int = 16) -> Claim:
    """Create the private directory, take the lock, replace a stale socket, bind and listen.

    ConfigError (one line) when the socket is in use by another loop, the directory is someone
    else's, or the path is unusable; nothing is left behind then."""
    gid = group_id(group)
    if len(os.fsencode(path)) > MAX_PATH:
        raise ConfigError(f"operator.socket: {path} is {len(os.fsencode(path))} bytes long; a Unix socket path "
                          f"may have at most {MAX_PATH} (set operator.socket to a shorter one)")
    d = path.parent
    _private_dir(d, gid)
    lock = path.with_name(path.name + ".lock")
    fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o600)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise
            pid = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise ConfigError(f"{path}: another loop (pid {pid}) holds this operator socket; this one does not "
                              f"start (stop that one, or give this config another operator.socket or name)") from None
        stale = False
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            st = None
        if st is not None:
            if not stat.S_ISSOCK(st.st_mode):
                raise ConfigError(f"{path}: exists and is not a socket; not replaced (remove it, or set "
                                  f"operator.socket)")
            if _answers(path):
                raise ConfigError(f"{path}: a process is listening on this socket (not a loop holding its lock); "
                                  f"this loop does not take it")
            os.unlink(path)  # stale: the loop that bound it is gone
            stale = True
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        try:
            sock.bind(os.fspath(path))
            os.chmod(path, 0o600 if gid is None else 0o660)
            if gid is not None:
                os.chown(path, -1, gid)
            sock.listen(backlog)
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return Claim(path, sock, fd, stale)
    except OSError as e:
        os.close(fd)
        raise ConfigError(f"{path}: cannot open the operator socket ({e.strerror or e})") from None
    except BaseException:
        os.close(fd)
        raise


def _private_dir(d: Path, gid: int | None) -> None:
    mode = 0o700 if gid is None else 0o710
    try:
        d.mkdir(mode=mode, parents=True, exist_ok=True)
        st = os.lstat(d)
    except OSError as e:
        raise ConfigError(f"{d}: cannot create the operator socket's directory ({e.strerror or e})") from None
    if not stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"{d}: is not a directory; the operator socket needs a private one")
    if st.st_uid != os.geteuid():
        raise ConfigError(f"{d}: belongs to uid {st.st_uid}, not to this user (uid {os.geteuid()}); the operator "
                          f"socket needs a directory of its own (set operator.socket)")
    if st.st_mode & 0o022:
        raise ConfigError(f"{d}: others may write into it (mode {stat.S_IMODE(st.st_mode):04o}); the operator "
                          f"socket needs a private directory (set operator.socket, or chmod go-w)")
    if gid is not None and st.st_gid != gid:
        os.chown(d, -1, gid)
    os.chmod(d, mode)


def _answers(path: Path) -> bool:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(0.5)
    try:
        s.connect(os.fspath(path))
        return True
    except OSError:
        return False
    finally:
        s.close()
