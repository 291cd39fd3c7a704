"""A recording directory owned by one run: locked for the whole run, never mixing two runs.

Two runs into the same directory used to truncate each other's telemetry and interleave
their events. Now a run takes an exclusive `flock` on `DIR/.pneuctl.lock` (which holds its
pid) for as long as it runs; a second run into that directory is refused at once, naming the
first one's pid. A directory that already holds a recording is refused unless the caller
asks to overwrite it; overwriting first moves every file a run writes there (telemetry,
events, config, summary, metrics, figures) aside into `DIR/.pneuctl-replaced/`, so old and new
files can never mix, and removes them when the new run closes its directory. The lock is
released by the kernel when the process dies, so a crashed run never leaves a stale lock.

A run that fails to start after it opened its directory (`discard`) removes what it wrote
there, and the directories it created, so a refused start leaves no half recording behind;
a recording it was to replace is put back as it was (a failed start destroys nothing).
"""

from __future__ import annotations

import errno
import fcntl
import os
import stat
from pathlib import Path

from hal.configfile import ConfigError

LOCK_NAME = ".pneuctl.lock"
REPLACED = ".pneuctl-replaced"  # the recording an --overwrite run replaces, until that run has started
# every file a run or `pneuctl plot` writes into a recording directory
RECORDING_FILES = ("telemetry", "events.jsonl", "config.json", "summary.json", "metrics.json")
FIGURE_SUFFIX = ".png"


def _remove_tree(d: Path) -> None:
    """`d` and the files in it (one level: what `open` moved aside), if it is there."""
    if not d.is_dir() or d.is_symlink():
        return
    for f in d.iterdir():
        try:
            f.unlink()
        except OSError:
            pass
    try:
        d.rmdir()
    except OSError:
        pass


def holds_recording(path: Path) -> list[str]:
    """The recording files already in `path` (empty: none)."""
    if not path.is_dir():
        return []
    found = [n for n in RECORDING_FILES if (path / n).exists()]
    return found + sorted(p.name for p in path.glob("*" + FIGURE_SUFFIX))


def recording_inputs(recording: str | os.PathLike) -> list[tuple[str, Path]]:
    """The files of a recording (a directory or its telemetry file) that a command reading it
    takes as input: what an output of that command may never name."""
    from pneuctl.recording.telemetry import FILE_NAME, resolve

    tel = resolve(recording)
    d = tel.parent
    named = [("the recording's telemetry", tel)]
    if tel.name == FILE_NAME or Path(recording).is_dir():
        named += [(f"the recording's {n}", d / n) for n in holds_recording(d) + [LOCK_NAME]
                  if n != FILE_NAME and (d / n).exists()]
    return named


def refuse_if_recorded(path: str | os.PathLike, overwrite: bool) -> None:
    """The check `RecordingDir.open` makes, without taking the lock: for a command line that
    wants to say no before it starts printing progress."""
    p = Path(path)
    if not str(path):
        raise ConfigError("--record: an empty path; give the directory to record into")
    try:
        if p.exists() and not p.is_dir():
            raise ConfigError(_not_a_dir(p))
        old = holds_recording(p)
    except OSError as e:  # a name too long, a loop of symlinks, a component that is no directory
        raise ConfigError(f"{_cut(p)}: cannot record there ({e.strerror or e})") from None
    if old and not overwrite:
        raise ConfigError(_holds(p, old))


def _cut(p: Path, n: int = 120) -> str:
    t = str(p)
    return t if len(t) <= n else t[:n] + "..."


def _not_a_dir(p: Path) -> str:
    try:
        regular = stat.S_ISREG(os.stat(p).st_mode)
    except OSError:
        regular = False
    if regular:
        return f"{p}: is a file, not a directory for a recording"
    return f"{p}: exists and is not a directory (a recording needs a directory)"


def _holds(p: Path, old: list[str]) -> str:
    return (f"{p}: holds a recording already ({', '.join(old[:4])}" + (", ..." if len(old) > 4 else "")
            + "); give --overwrite to replace it, or choose another directory")


class RecordingDir:
    """Open with `RecordingDir.open(path, overwrite)`; `close()` releases the lock."""

    def __init__(self, path: Path, fd: int, created: Path | None = None):
        self.path = path
        self._fd: int | None = fd
        self.created = created  # the outermost directory `open` made (None: it existed)

    @classmethod
    def open(cls, path: str | os.PathLike, overwrite: bool = False) -> RecordingDir:
        p = Path(path)
        created = None
        for d in (p, *p.parents):  # the outermost of the directories mkdir is about to make
            if os.path.lexists(d):
                break
            created = d
        try:
            p.mkdir(parents=True, exist_ok=True)
        except FileExistsError:
            raise ConfigError(_not_a_dir(p)) from None
        except OSError as e:
            raise ConfigError(f"{p}: cannot create the recording directory ({e.strerror})") from None
        try:
            # never through a symlink: the lock file is truncated, and it must be ours to truncate
            fd = os.open(p / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC, 0o644)
        except OSError as e:
            why = "its lock file is a symlink" if e.errno == errno.ELOOP else e.strerror
            raise ConfigError(f"{p}: cannot write a recording there ({why})") from None
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise ConfigError(f"{p}: cannot write a recording there ({LOCK_NAME} is not a regular file)")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            other = _read_pid(fd)
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise ConfigError(f"{p}: in use by another pneuctl run" + (f" (pid {other})" if other else "")
                                  + "; choose another directory") from None
            raise ConfigError(f"{p}: cannot lock the recording directory ({e.strerror})") from None
        try:
            old = holds_recording(p)
            if old and not overwrite:
                raise ConfigError(_holds(p, old))
            aside = p / REPLACED
            _remove_tree(aside)  # left by a run killed before it closed: that run had started
            if os.path.lexists(aside):
                raise ConfigError(f"{p}: cannot write a recording there ({REPLACED} is not a directory of ours)")
            if old:
                aside.mkdir()
                for name in old:
                    os.rename(p / name, aside / name)
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except BaseException:
            os.close(fd)  # closing releases the lock
            raise
        return cls(p, fd, created)

    def close(self) -> None:
        """The run is over: the recording it replaced is removed, the lock released."""
        if self._fd is not None:
            _remove_tree(self.path / REPLACED)
            fd, self._fd = self._fd, None
            os.close(fd)

    def discard(self) -> None:
        """A run that did not start: remove the files it wrote, then (unlocked) the lock file
        and the directories `open` created, as far as they are empty. Never raises."""
        for name in RECORDING_FILES:
            try:
                (self.path / name).unlink()
            except OSError:
                pass
        aside = self.path / REPLACED
        if self._fd is not None and aside.is_dir():  # the replaced recording back where it was
            for f in aside.iterdir():
                try:
                    os.rename(f, self.path / f.name)
                except OSError:
                    pass
            try:
                aside.rmdir()
            except OSError:
                pass
        self.close()
        try:
            (self.path / LOCK_NAME).unlink()
        except OSError:
            pass
        if self.created is None:
            return
        d = self.path
        while True:
            try:
                d.rmdir()
            except OSError:
                return  # not empty (someone else's files), or gone already
            if d == self.created:
                return
            d = d.parent

    def __enter__(self) -> RecordingDir:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _read_pid(fd: int) -> int | None:
    try:
        return int(os.pread(fd, 32, 0).decode().strip() or 0) or None
    except (OSError, ValueError):
        return None
