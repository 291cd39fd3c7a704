"""Where the operator socket is and who owns it: what the loop that claims it and the clients
that look for it share.

    path       `operator.socket`, else $XDG_RUNTIME_DIR/pneuctl/NAME.sock (NAME: the config's
               `name`, else the config file's stem), else /run/pneuctl-UID/NAME.sock when /run
               is writable (root), else TMPDIR/pneuctl-UID/NAME.sock. A client finds the same
               path from the same config (`--config`), or is given it (`--socket`).
    claim      before the loop starts: the directory is created owner-only (0700; 0710 with
               `operator.group`) or, if it exists, is used as it is (never chmod-ed) when
               only its owner, we or root, can replace the socket in it (writable by nobody
               else, or sticky); a lock file beside the socket (flock, dies with the process;
               one it did not write is never overwritten) makes a second loop refuse to
               start, naming the first one's pid; a socket that is still answering is never
               taken; a stale one (nobody listening) is replaced; anything else at the path
               is refused. The socket is bound with mode 0600 (0660 with a group) already,
               so nobody else can reach it before it is ready.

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


LOCK_HEAD = "pneuctl operator lock\n"  # a lock file's first line, then the holder's pid
MAX_LOCK = 256  # bytes of a lock file read: ours are well under this


def claim(path: Path, group: int | str | None = None, backlog: int = 16) -> Claim:
    """Create the private directory, take the lock, replace a stale socket, bind and listen.

    ConfigError (one line) when the socket is in use by another loop, the directory is someone
    else's or others may write into it, the lock's path holds a file that is not a lock of
    ours, or the path is unusable; nothing is left behind then, and nothing that was there
    before is changed (a directory we did not create keeps its mode)."""
    gid = group_id(group)
    raw = os.fsencode(path)
    if b"\0" in raw:
        raise ConfigError(f"operator.socket: {_cut(path)} holds a NUL character; a path may not")
    if len(raw) > MAX_PATH:
        raise ConfigError(f"operator.socket: {_cut(path)} is {len(raw)} bytes long; a Unix socket path "
                          f"may have at most {MAX_PATH} (set operator.socket to a shorter one)")
    if not path.name or path.name in (".", ".."):
        raise ConfigError(f"operator.socket: {_cut(path)} names a directory, not a socket in one")
    d = path.parent
    _socket_dir(d, gid)
    lock = path.with_name(path.name + ".lock")
    fd = _lock_file(lock)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise
            pid = _lock_pid(fd) or "?"
            raise ConfigError(f"{path}: another loop (pid {pid}) holds this operator socket; this one does not "
                              f"start (stop that one, or give this config another operator.socket or name)") from None
        if _lock_pid(fd) is None:  # held by nobody, and not a lock's content: somebody's file
            raise ConfigError(f"{lock}: exists and is not a pneuctl lock file; not overwritten (remove it, or "
                              f"set operator.socket)")
        stale = False
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            st = None
        if st is not None:
            if not stat.S_ISSOCK(st.st_mode):
                raise ConfigError(f"{path}: exists and is not a socket; not replaced (remove it, or set "
                                  f"operator.socket)")
            if st.st_uid != os.geteuid():
                raise ConfigError(f"{path}: a socket of uid {st.st_uid}'s; not replaced (set operator.socket)")
            if _answers(path):
                raise ConfigError(f"{path}: a process is listening on this socket (not a loop holding its lock); "
                                  f"this loop does not take it")
            os.unlink(path)  # stale: the loop that bound it is gone
            stale = True
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        mode = 0o600 if gid is None else 0o660
        try:
            # bound with its final mode already (the directory need not be private): nobody
            # else can connect between the bind and the chmod
            old = os.umask(0o177)
            try:
                sock.bind(os.fspath(path))
            finally:
                os.umask(old)
            if gid is not None:
                os.chown(path, -1, gid)
                os.chmod(path, mode)
            sock.listen(backlog)
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{LOCK_HEAD}{os.getpid()}\n".encode(), 0)
        return Claim(path, sock, fd, stale)
    except OSError as e:
        os.close(fd)
        raise ConfigError(f"{path}: cannot open the operator socket ({e.strerror or e})") from None
    except BaseException:
        os.close(fd)
        raise


def _cut(path: Path | str, n: int = 80) -> str:
    s = os.fspath(path)
    return repr(s) if len(s) <= n else repr(s[:n]) + f"... ({len(s)} characters)"


def _socket_dir(d: Path, gid: int | None) -> None:
    """The socket's directory: created owner-only (0700; 0710 with a group) when it does not
    exist, else used as it is, never chmod-ed (it may be /etc or a user's own folder), if
    nobody but its owner can replace the socket in it: ours or root's, and writable by
    nobody else unless sticky (like /tmp: then only the owner of the socket may remove it)."""
    mode = 0o700 if gid is None else 0o710
    created = False
    try:
        if not os.path.lexists(d):
            d.parent.mkdir(mode=0o755, parents=True, exist_ok=True)
            try:
                os.mkdir(d, mode)
                created = True
            except FileExistsError:
                pass  # a race with another loop: judged below like any directory that exists
        st = os.stat(d)
    except (NotADirectoryError, FileExistsError):  # a part of the path is a file
        raise ConfigError(f"{d}: a path through a file, not a directory; the operator socket needs a directory "
                          f"(set operator.socket)") from None
    except OSError as e:
        raise ConfigError(f"{d}: cannot create the operator socket's directory ({e.strerror or e})") from None
    if not stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"{d}: is not a directory; the operator socket needs a directory (set operator.socket)")
    if created:
        if gid is not None and st.st_gid != gid:
            os.chown(d, -1, gid)
        os.chmod(d, mode)  # mkdir's mode went through the umask
        return
    me = os.geteuid()
    if st.st_uid not in (me, 0):
        raise ConfigError(f"{d}: belongs to uid {st.st_uid}, not to this user (uid {me}) or root; the operator "
                          f"socket needs a directory nobody else can change (set operator.socket)")
    if st.st_mode & 0o022 and not st.st_mode & stat.S_ISVTX:
        raise ConfigError(f"{d}: others may write into it (mode {stat.S_IMODE(st.st_mode):04o}) and it is not "
                          f"sticky, so they could replace the socket; the operator socket needs a directory "
                          f"only its owner can change (set operator.socket, or chmod go-w)")


def _lock_file(lock: Path) -> int:
    """The lock file's descriptor: created (ours, 0600), or an existing regular file of ours,
    whatever it holds (judged once it is locked: `_lock_pid`)."""
    flags = os.O_RDWR | os.O_CLOEXEC | os.O_NOFOLLOW | os.O_NONBLOCK
    try:
        return os.open(lock, flags | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        pass
    except OSError as e:
        raise ConfigError(f"{lock}: cannot create the operator socket's lock file ({e.strerror or e})") from None
    try:
        fd = os.open(lock, flags)
    except OSError as e:
        what = "a symbolic link" if e.errno == errno.ELOOP else "a directory" if e.errno == errno.EISDIR else None
        if what:
            raise ConfigError(f"{lock}: exists and is {what}, not a pneuctl lock file; not used (remove it, or "
                              f"set operator.socket)") from None
        raise ConfigError(f"{lock}: cannot open the operator socket's lock file ({e.strerror or e})") from None
    st = os.fstat(fd)
    why = ("is not a regular file" if not stat.S_ISREG(st.st_mode) else
           f"belongs to uid {st.st_uid}, not to this user" if st.st_uid != os.geteuid() else
           f"holds {st.st_size} bytes" if st.st_size > MAX_LOCK else None)
    if why:
        os.close(fd)
        raise ConfigError(f"{lock}: exists and {why}: not a pneuctl lock file; not overwritten (remove it, or "
                          f"set operator.socket)")
    return fd


def _lock_pid(fd: int) -> str | None:
    """The pid a lock file names ("" for an empty one: a loop died between creating and writing
    it), or None when the file is not a lock: somebody else's file that must not be overwritten.
    The first releases wrote the pid alone; those are ours too."""
    text = os.pread(fd, MAX_LOCK + 1, 0).decode(errors="replace")
    if text == "":
        return ""
    body = text[len(LOCK_HEAD):] if text.startswith(LOCK_HEAD) else text
    pid = body.strip()
    return pid if pid.isdigit() and body == pid + "\n" and len(pid) < 12 else None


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
