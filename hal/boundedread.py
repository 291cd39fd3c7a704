"""Reading a file pneuctl is given, bounded before it can cost much.

Every file pneuctl opens (configs and scenarios, the CAN database, a recording's telemetry
header, events and JSON files) is named by a user, and a path can name anything: a named pipe
whose open or read blocks forever, `/dev/zero` that streams until memory runs out, a
directory, a socket, a symlink loop, a file far larger than any real one of its kind. So one
reader checks what the path names with `os.stat` before opening it (regular files only),
opens it non-blocking (if the path was swapped for a FIFO after the stat, the open must not
wait) and checks the opened file again, and reads at most a size cap that belongs to the kind
of file. Its errors are one reason each, without the path (the caller says which file, and
how it came to read it), and never the file's content.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import BinaryIO

_SPECIAL = ((stat.S_ISFIFO, "a named pipe (FIFO)"), (stat.S_ISCHR, "a character device"),
            (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


class UnreadableFile(ValueError):
    """A path that does not name a readable file of the kind asked for: one reason, no path."""


def size_text(n: int) -> str:
    """A size cap as people write it: 256 KiB, 16 MiB."""
    for unit, shift in (("MiB", 20), ("KiB", 10)):
        if n >= 1 << shift and n % (1 << shift) == 0:
            return f"{n >> shift} {unit}"
    return f"{n} bytes"


def _refuse_special(mode: int, kind: str) -> None:
    if stat.S_ISDIR(mode):
        raise UnreadableFile(f"is a directory, not a {kind}")
    for test, what in _SPECIAL:
        if test(mode):
            raise UnreadableFile(f"is {what}, not a {kind}")
    if not stat.S_ISREG(mode):
        raise UnreadableFile(f"is not a regular file, not a {kind}")


def _reason(e: OSError) -> str:
    if isinstance(e, FileNotFoundError):
        return "file not found"
    return f"cannot read ({e.strerror or type(e).__name__})"


@contextmanager
def opened(path: str | os.PathLike, kind: str, limit: int | None = None,
           check: Callable[[os.stat_result], None] | None = None) -> Iterator[tuple[BinaryIO, int]]:
    """The regular file at `path`, open for reading, and its size; UnreadableFile otherwise.

    `limit` refuses a larger file before it is opened; `check(stat)` is the caller's own test of
    what the path names (a config's name), made before the open too. The file object reads from
    the start; reading more than the size the stat gave is the caller's bound to keep.
    """
    try:
        if "\0" in os.fspath(path):
            raise UnreadableFile("a path must not contain a NUL character")
        st = os.stat(path)
    except OSError as e:
        raise UnreadableFile(_reason(e)) from None
    _refuse_special(st.st_mode, kind)
    if check is not None:
        check(st)
    if limit is not None and st.st_size > limit:
        raise UnreadableFile(f"{st.st_size} bytes is too large for a {kind} (at most {size_text(limit)} = "
                             f"{limit} bytes)")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
                     | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise UnreadableFile(_reason(e)) from None
    try:
        st = os.fstat(fd)
        _refuse_special(st.st_mode, kind)
        f = os.fdopen(fd, "rb", buffering=0)
    except BaseException:
        os.close(fd)
        raise
    with f:
        yield f, st.st_size  # type: ignore[misc]


def read_prefix(f: BinaryIO, n: int) -> bytes:
    """Up to `n` bytes from `f`, continued after short reads; fewer only at the end of the file."""
    chunks, got = [], 0
    while got < n:
        try:
            b = f.read(n - got)
        except OSError as e:
            raise UnreadableFile(_reason(e)) from None
        if not b:
            break
        chunks.append(b)
        got += len(b)
    return b"".join(chunks)


def read_bounded(path: str | os.PathLike, kind: str, limit: int,
                 check: Callable[[os.stat_result], None] | None = None) -> bytes:
    """The whole content of the regular file at `path`, at most `limit` bytes; UnreadableFile
    otherwise (a file that grew past the cap after the stat is refused too)."""
    with opened(path, kind, limit, check) as (f, _size):
        data = read_prefix(f, limit + 1)
    if len(data) > limit:
        raise UnreadableFile(f"more than {limit} bytes is too large for a {kind} (at most {size_text(limit)})")
    return data


def read_text(path: str | os.PathLike, kind: str, limit: int,
              check: Callable[[os.stat_result], None] | None = None) -> str:
    """read_bounded, decoded as UTF-8 (UnreadableFile naming the first byte that is not)."""
    return decode(read_bounded(path, kind, limit, check))


def decode(data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise UnreadableFile(f"not a UTF-8 text file (byte {e.start})") from None
