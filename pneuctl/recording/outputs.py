"""The files a command writes: never one of its inputs, never each other, never half written.

One rule for every command that writes files (docs/design.md, "Files pneuctl reads and
writes"): an output path may not name an existing input of the command (the recording it
exports or plots, the README it reads) nor another of its outputs. Paths are compared as the
files they name: through symlinks (`os.path.realpath`) and, for files that exist, by device
and inode, so a hard link is caught too. `check_outputs` refuses with one line naming both.

`atomic(path)` then writes each output into a new file in the same directory and renames it
over `path` only when it is complete: a full disk or a killed process leaves the old file (or
none), never half of one, and the rename replaces the name, so whatever else links to the old
file keeps its content. A symlink is followed: its target is what gets replaced.
"""

from __future__ import annotations

import os
import secrets
import stat
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from hal.configfile import ConfigError

Named = tuple[str, "str | os.PathLike[str]"]  # (what it is, as a message names it; the path)


def _identity(path: str | os.PathLike[str]) -> tuple[str, tuple[int, int] | None]:
    real = os.path.realpath(path)
    try:
        st = os.stat(real)
    except OSError:
        return real, None
    return real, (st.st_dev, st.st_ino)


def _same(a: tuple[str, tuple[int, int] | None], b: tuple[str, tuple[int, int] | None]) -> bool:
    return a[0] == b[0] or (a[1] is not None and a[1] == b[1])


def check_outputs(inputs: Iterable[Named], outputs: Iterable[Named]) -> None:
    """ConfigError (one line) when an output names an input or an earlier output, or names
    something that is not a regular file (a directory, a device, a FIFO: an output is a file)."""
    ins = [(what, p, _identity(p)) for what, p in inputs]
    seen: list[tuple[str, str | os.PathLike[str], tuple[str, tuple[int, int] | None]]] = []
    for what, p, ident in [(what, p, _identity(p)) for what, p in outputs]:
        for in_what, in_p, in_ident in ins:
            if _same(ident, in_ident):
                raise ConfigError(f"{what} {p}: is {in_what} {in_p}, an input of this command; choose another "
                                  f"path for the output")
        for out_what, out_p, out_ident in seen:
            if _same(ident, out_ident):
                raise ConfigError(f"{what} {p}: is the same file as {out_what} {out_p}; give each output a path "
                                  f"of its own")
        try:
            mode = os.stat(ident[0]).st_mode
        except OSError:
            mode = None
        if mode is not None and not stat.S_ISREG(mode):
            kind = "a directory" if stat.S_ISDIR(mode) else "not a regular file"
            raise ConfigError(f"{what} {p}: is {kind}; an output is a regular file (new or replaced)")
        seen.append((what, p, ident))


@contextmanager
def atomic(path: str | os.PathLike[str], what: str = "") -> Iterator[BinaryIO]:
    """A binary file to write `path`'s new content into; renamed over `path` when the block
    ends without an exception, removed otherwise. An OSError (the directory cannot take the
    file, the disk is full) names `path` as `what path`, not the temporary file."""
    target = Path(os.path.realpath(path))
    tmp = target.parent / f".{target.name}.{secrets.token_hex(4)}.part"
    shown = f"{what} {path}" if what else str(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
    except OSError as e:  # named by the path asked for: the temporary name means nothing to anyone
        raise OSError(e.errno, e.strerror, shown) from None
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError) and e.filename in (None, str(tmp)):
            raise OSError(e.errno, e.strerror, shown) from None
        raise


def write_bytes(path: str | os.PathLike[str], data: bytes, what: str = "") -> None:
    """`path`'s new content, all of it or none (see `atomic`)."""
    with atomic(path, what) as f:
        f.write(data)


def write_text(path: str | os.PathLike[str], text: str, what: str = "") -> None:
    write_bytes(path, text.encode("utf-8"), what)
