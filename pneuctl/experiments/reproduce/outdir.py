"""The directory of a report: refused when it holds one already, cleared of stale runs."""

from __future__ import annotations

from pathlib import Path

from hal.configfile import ConfigError
from pneuctl.experiments.reproduce.report import REPORT_FILES
from pneuctl.recording.directory import RecordingDir, holds_recording


def check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse (ConfigError) a DIR that holds a report, runs or figures, unless `overwrite`."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: is a file, not a directory for a report")
    if overwrite or not out.is_dir():
        return
    old = [n for n in REPORT_FILES if (out / n).exists()] + holds_recording(out)
    old += sorted(str(p.relative_to(out)) for p in _recorded_runs(out))
    if old:
        raise ConfigError(f"{out}: holds a report or recordings already ({', '.join(sorted(set(old))[:4])}"
                          + (", ..." if len(set(old)) > 4 else "")
                          + "); give --overwrite to replace them, or choose another directory")


def _recorded_runs(out: Path) -> list[Path]:
    runs = out / "runs"
    return [d for d in sorted(runs.glob("*/*")) if d.is_dir() and holds_recording(d)] if runs.is_dir() else []


def remove_stale_runs(out: Path, keep: set[str]) -> None:
    """Remove the recordings of an earlier report that this one does not make (a full report
    after --quick keeps nothing stale; a --quick after a full one must not show old runs)."""
    for d in _recorded_runs(out):
        if str(d) in keep:
            continue
        RecordingDir.open(d, overwrite=True).close()  # removes exactly the files a run writes
        (d / ".pneuctl.lock").unlink(missing_ok=True)
        try:
            d.rmdir()
        except OSError:
            pass  # something else lives there: leave it
