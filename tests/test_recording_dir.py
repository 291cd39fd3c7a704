"""A recording directory belongs to one run (pneuctl/recording/directory.py): locked for the
whole run, a directory that holds a recording refused unless --overwrite, overwriting never
mixes old and new files, and the messages about it are true."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from hal.configfile import ConfigError
from pneuctl.cli import main
from pneuctl.config import load_config
from pneuctl.recording.directory import LOCK_NAME, RecordingDir, holds_recording
from pneuctl.recording.telemetry import load
from pneuctl.runtime.session import Recording, Session

REPO = Path(__file__).resolve().parent.parent
SIL_YAML = REPO / "config" / "sil.yaml"
SCENARIO = REPO / "config" / "scenarios" / "torque-step.yaml"


def test_a_second_run_into_a_locked_directory_is_refused(tmp_path):
    d = tmp_path / "rec"
    with RecordingDir.open(d):
        with pytest.raises(ConfigError) as e:
            RecordingDir.open(d)
        assert e.value.lines == [f"{d}: in use by another pneuctl run (pid {os.getpid()}); choose another directory"]
    RecordingDir.open(d).close()  # released: free again


def test_the_lock_holds_across_processes_and_dies_with_its_owner(tmp_path):
    d = tmp_path / "rec"
    code = (f"from pneuctl.recording.directory import RecordingDir\nimport sys, time\n"
            f"r = RecordingDir.open({str(d)!r})\nprint('locked', flush=True)\ntime.sleep(60)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "locked"
        with pytest.raises(ConfigError, match=rf"in use by another pneuctl run \(pid {p.pid}\)"):
            RecordingDir.open(d)
    finally:
        p.kill()  # like kill -9: the kernel drops the lock with the process
        p.wait()
    RecordingDir.open(d).close()


def test_a_recording_is_refused_unless_overwrite_and_overwrite_leaves_no_old_file(tmp_path):
    cfg = load_config(SIL_YAML)
    d = tmp_path / "rec"
    with Session.open(cfg, realtime=False, record=d) as s:
        s.run(50)
    (d / "overview.png").write_bytes(b"old figure")
    (d / "metrics.json").write_text("{}")
    (d / "notes.txt").write_text("the operator's own notes")
    assert set(holds_recording(d)) == {"telemetry", "events.jsonl", "config.json", "metrics.json", "overview.png"}
    with pytest.raises(ConfigError) as e:
        Session.open(cfg, realtime=False, record=d)
    (line,) = e.value.lines
    assert line.startswith(f"{d}: holds a recording already (telemetry, events.jsonl, config.json, metrics.json")
    assert "give --overwrite to replace it" in line
    assert len(load(d)["t"]) == 51  # refusing touched nothing
    with Session.open(cfg, realtime=False, record=Recording(d, overwrite=True)) as s:
        s.run(20)
    assert len(load(d)["t"]) == 21  # the new run only
    assert not (d / "overview.png").exists() and not (d / "metrics.json").exists()
    assert (d / "notes.txt").read_text() == "the operator's own notes"  # not ours: kept
    assert (d / LOCK_NAME).exists() and not (d / ".pneuctl-replaced").exists()


def test_sim_twice_into_one_directory(tmp_path):
    out = tmp_path / "out"
    args = ["sim", str(SCENARIO), "--out", str(out), "--duration", "0.2"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2 and r.stderr.count("\n") == 1
    assert "holds a recording already" in r.stderr and "--overwrite" in r.stderr and "Traceback" not in r.output
    r = CliRunner().invoke(main, args + ["--overwrite"])
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize("where, why", [("/proc/pneuctl-x", "cannot create the recording directory"),
                                        ("FILE", "is a file, not a directory for a recording")])
def test_a_directory_that_cannot_hold_a_recording_is_one_true_line(tmp_path, where, why):
    if where == "FILE":
        f = tmp_path / "plain"
        f.write_text("x")
        where = str(f)
    r = CliRunner().invoke(main, ["run", "--config", str(SIL_YAML), "--duration", "0.1", "--record", where])
    assert r.exit_code == 2, r.output
    (line,) = [x for x in r.stderr.splitlines() if x.strip()]
    assert line.startswith(f"{where}: {why}")
    assert "readable" not in r.output


def test_a_foreign_file_where_a_replaced_recording_goes_is_one_line(tmp_path):
    from pneuctl.recording.directory import REPLACED, RecordingDir

    d = tmp_path / "rec"
    d.mkdir()
    (d / "telemetry").write_bytes(b"old")
    (d / REPLACED).symlink_to(tmp_path)  # not ours: never followed, never removed
    with pytest.raises(ConfigError) as e:
        RecordingDir.open(d, overwrite=True)
    (line,) = e.value.lines
    assert line == f"{d}: cannot write a recording there ({REPLACED} is not a directory of ours)"
    assert (d / "telemetry").read_bytes() == b"old" and (d / REPLACED).is_symlink()
