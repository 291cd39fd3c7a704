"""Claiming the operator socket (pneuctl/operator/endpoint.py) on paths of every kind: it never
changes what it did not create (a directory's mode, a file at the lock's or the socket's
path), refuses a directory others could replace the socket in, and says each refusal in one
line naming the path."""

from __future__ import annotations

import os
import socket
import stat

import pytest

from hal.configfile import ConfigError
from pneuctl.operator.endpoint import LOCK_HEAD, claim


def mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def refused(path, match: str) -> str:
    with pytest.raises(ConfigError) as e:
        claim(path)
    text = str(e.value)
    assert "\n" not in text and match in text, text
    return text


def test_an_existing_directory_keeps_its_mode_and_a_file_named_like_the_lock_is_not_overwritten(tmp_path):
    d = tmp_path / "etc"
    d.mkdir()
    os.chmod(d, 0o755)
    lock = d / "important.lock"
    lock.write_text("the user's own data\n")
    refused(d / "important", f"{lock}: exists and is not a pneuctl lock file; not overwritten")
    assert lock.read_text() == "the user's own data\n" and mode(d) == 0o755
    assert not (d / "important").exists()
    lock.unlink()
    c = claim(d / "important")
    try:
        assert mode(d) == 0o755  # used as it is
        assert mode(d / "important") == 0o600  # bound owner-only: the directory is not private
        assert (d / "important.lock").read_text() == f"{LOCK_HEAD}{os.getpid()}\n"
    finally:
        c.release()
    assert mode(d) == 0o755


def test_a_directory_it_creates_is_owner_only(tmp_path):
    c = claim(tmp_path / "new" / "deeper" / "x.sock")
    try:
        assert mode(tmp_path / "new" / "deeper") == 0o700
    finally:
        c.release()


def test_a_stale_lock_of_ours_is_taken_over_and_a_live_one_refuses(tmp_path):
    d = tmp_path / "s"
    d.mkdir(mode=0o700)
    for old in ("4242\n", f"{LOCK_HEAD}4242\n", ""):  # the first releases' format, today's, a loop that died early
        (d / "x.sock.lock").write_text(old)
        c = claim(d / "x.sock")
        try:
            assert (d / "x.sock.lock").read_text() == f"{LOCK_HEAD}{os.getpid()}\n"
            refused(d / "x.sock", f"another loop (pid {os.getpid()}) holds this operator socket")
        finally:
            c.release()


def test_directories_others_could_replace_the_socket_in(tmp_path):
    open_dir = tmp_path / "open"
    open_dir.mkdir()
    os.chmod(open_dir, 0o777)
    refused(open_dir / "x.sock", "others may write into it (mode 0777) and it is not sticky")
    assert mode(open_dir) == 0o777
    group = tmp_path / "group"
    group.mkdir()
    os.chmod(group, 0o775)
    refused(group / "x.sock", "others may write into it (mode 0775)")
    sticky = tmp_path / "tmp"  # like /tmp: only a file's owner may remove it
    sticky.mkdir()
    os.chmod(sticky, 0o1777)
    c = claim(sticky / "x.sock")
    try:
        assert mode(sticky) == 0o1777 and mode(sticky / "x.sock") == 0o600
    finally:
        c.release()
    if os.geteuid() == 0:  # as root: a directory of another user's
        other = tmp_path / "other"
        other.mkdir(mode=0o700)
        os.chown(other, 65534, 65534)
        refused(other / "x.sock", "belongs to uid 65534")


def test_what_the_paths_name_is_checked(tmp_path):
    d = tmp_path / "s"
    d.mkdir(mode=0o700)
    (d / "file").write_text("x")
    refused(d / "file" / "x.sock", f"{d / 'file'}: is not a directory; the operator socket needs a directory")
    refused(d / "file" / "sub" / "x.sock", f"{d / 'file' / 'sub'}: a path through a file, not a directory")
    (d / "plain").write_text("keep me")
    refused(d / "plain", "exists and is not a socket; not replaced")
    assert (d / "plain").read_text() == "keep me"
    (d / "dir").mkdir()
    refused(d / "dir", "exists and is not a socket; not replaced")
    os.mkfifo(d / "fifo")
    refused(d / "fifo", "exists and is not a socket")
    os.symlink("/dev/zero", d / "link")
    refused(d / "link", "exists and is not a socket")
    assert (d / "plain").read_text() == "keep me" and (d / "dir").is_dir()
    refused(tmp_path / "a\0b.sock", "holds a NUL character")
    refused(tmp_path / ("x" * 120 + ".sock"), "a Unix socket path may have at most 107")


def test_what_the_lock_path_names_is_checked(tmp_path):
    d = tmp_path / "s"
    d.mkdir(mode=0o700)
    lock = d / "x.sock.lock"
    cases = {
        "a symbolic link": lambda: os.symlink("/dev/zero", lock),
        "a directory": lambda: lock.mkdir(),
        "is not a regular file": lambda: os.mkfifo(lock),  # opened without blocking, never read
        "holds 100000 bytes": lambda: lock.write_bytes(b"1" * 100000),
        "is not a pneuctl lock file": lambda: lock.write_bytes(b"\x00\xff binary"),
    }
    for what, make in cases.items():
        make()
        refused(d / "x.sock", what)
        assert not (d / "x.sock").exists()
        if lock.is_dir() and not lock.is_symlink():
            lock.rmdir()
        else:
            lock.unlink()


def test_a_socket_of_another_process_that_listens_is_not_taken(tmp_path):
    d = tmp_path / "s"
    d.mkdir(mode=0o700)
    live = socket.socket(socket.AF_UNIX)
    live.bind(str(d / "x.sock"))
    live.listen(1)
    try:
        refused(d / "x.sock", "a process is listening on this socket")
        assert (d / "x.sock").exists()
    finally:
        live.close()


CLAIMER = """
import sys
from hal.configfile import ConfigError
from pneuctl.operator.endpoint import claim
try:
    c = claim(__import__("pathlib").Path(sys.argv[1]))
except ConfigError as e:
    print("refused", e, flush=True)
    sys.exit(0)
print("claimed", flush=True)
sys.stdin.read()  # hold it until the test closes our stdin
c.release()
"""


def test_loops_claiming_one_socket_at_once_one_wins_the_others_refuse_in_one_line(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "race" / "x.sock"  # its directory created by whichever comes first
    procs = [subprocess.Popen([sys.executable, "-c", CLAIMER, str(path)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True) for _ in range(6)]
    try:
        first = [p.stdout.readline().strip() for p in procs]
    finally:
        for p in procs:
            p.stdin.close()
            p.wait(60)
    assert sum(x == "claimed" for x in first) == 1, first
    for x in first:
        assert x == "claimed" or x.startswith("refused ") and ("another loop (pid " in x or
                                                               "a process is listening on this socket" in x), x
    assert mode(tmp_path / "race") == 0o700
