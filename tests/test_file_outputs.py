"""What a command writes (pneuctl/recording/outputs.py): never one of its inputs (through
symlinks and hard links), never one output over another, whole or not at all; and every path
argument of the command line refuses what names no file (empty, whitespace, NUL)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from hal.configfile import ConfigError
from pneuctl.cli import main
from pneuctl.recording.outputs import atomic, check_outputs
from pneuctl.recording.telemetry import load

REPO = Path(__file__).resolve().parent.parent
SCENARIO = str(REPO / "config" / "scenarios" / "contact-loss.yaml")
SIL_YAML = str(REPO / "config" / "sil.yaml")


@pytest.fixture
def rec(tmp_path) -> Path:
    d = tmp_path / "rec"
    r = CliRunner().invoke(main, ["sim", SCENARIO, "--out", str(d), "--duration", "0.05"])
    assert r.exit_code == 0, r.output
    return d


def one_line(r) -> str:
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit)), r.exception
    lines = [x for x in r.stderr.splitlines() if x.strip() and x.strip() != "simulating"
             and not x.startswith(("Usage:", "Try "))]
    assert len(lines) == 1, r.stderr
    return lines[0]


def contents(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


@pytest.mark.parametrize("opt, name", [("--csv", "telemetry"), ("--mat", "events.jsonl"), ("--csv", "config.json"),
                                       ("--mat", "metrics.json"), ("--csv", ".pneuctl.lock")])
def test_export_never_writes_over_a_file_of_the_recording(rec, opt, name):
    before = contents(rec)
    line = one_line(CliRunner().invoke(main, ["export", str(rec), opt, str(rec / name)]))
    assert line.startswith(f"{opt} {rec / name}: is the recording's ") and "an input of this command" in line
    assert contents(rec) == before
    r = CliRunner().invoke(main, ["plot", str(rec)])  # the recording is still whole
    assert r.exit_code == 0, r.output


def test_export_of_the_telemetry_file_guards_its_directory_too(rec):
    before = contents(rec)
    line = one_line(CliRunner().invoke(main, ["export", str(rec / "telemetry"), "--mat", str(rec / "events.jsonl")]))
    assert "is the recording's events.jsonl" in line
    assert contents(rec) == before


def test_export_through_a_symlink_or_a_hard_link_to_an_input_is_refused(rec, tmp_path):
    before = contents(rec)
    (tmp_path / "link.csv").symlink_to(rec / "telemetry")
    os.link(rec / "events.jsonl", tmp_path / "hard.mat")
    line = one_line(CliRunner().invoke(main, ["export", str(rec), "--csv", str(tmp_path / "link.csv")]))
    assert line.startswith(f"--csv {tmp_path / 'link.csv'}: is the recording's telemetry")
    line = one_line(CliRunner().invoke(main, ["export", str(rec), "--mat", str(tmp_path / "hard.mat")]))
    assert line.startswith(f"--mat {tmp_path / 'hard.mat'}: is the recording's events.jsonl")
    assert contents(rec) == before


def test_csv_and_mat_on_one_path_are_refused(rec, tmp_path):
    out = tmp_path / "x"
    line = one_line(CliRunner().invoke(main, ["export", str(rec), "--csv", str(out), "--mat", str(out)]))
    assert line == f"--mat {out}: is the same file as --csv {out}; give each output a path of its own"
    assert not out.exists()


def test_export_writes_both_files_whole_and_names_them_as_given(rec, tmp_path):
    r = CliRunner().invoke(main, ["export", str(rec), "--csv", str(tmp_path / "x.csv"), "--mat", str(tmp_path / "m")])
    assert r.exit_code == 0, r.output
    n = len(load(rec)["t"])
    assert len((tmp_path / "x.csv").read_text().splitlines()) == n + 1
    assert (tmp_path / "m").exists() and not (tmp_path / "m.mat").exists()  # savemat would append .mat to a name
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


@pytest.mark.parametrize("target, why", [("DIR", "is a directory"),
                                         ("/dev/null", "is not a regular file; an output is a regular file"),
                                         ("FIFO", "is not a regular file; an output is a regular file")])
def test_an_output_that_is_no_regular_file_is_refused(rec, tmp_path, target, why):
    if target == "DIR":
        target = str(tmp_path / "d")
        os.mkdir(target)
    elif target == "FIFO":
        target = str(tmp_path / "fifo")
        os.mkfifo(target)
    line = one_line(CliRunner().invoke(main, ["export", str(rec), "--mat", target]))
    assert "--mat" in line and target in line and why in line, line


def test_export_into_a_missing_directory_is_one_line(rec, tmp_path):
    out = tmp_path / "no" / "x.csv"
    line = one_line(CliRunner().invoke(main, ["export", str(rec), "--csv", str(out)]))
    assert line == f"--csv {out}: No such file or directory"


def test_a_failed_write_leaves_the_old_file_and_no_part_file(tmp_path):
    out = tmp_path / "x.csv"
    out.write_text("old")
    with pytest.raises(OSError):
        with atomic(out, "--csv") as f:
            f.write(b"half")
            raise OSError(28, "No space left on device")
    assert out.read_text() == "old" and os.listdir(tmp_path) == ["x.csv"]
    with atomic(out) as f:
        f.write(b"new")
    assert out.read_text() == "new"


def test_atomic_replaces_a_symlinks_target_not_the_link(tmp_path):
    (tmp_path / "real").write_text("old")
    (tmp_path / "link").symlink_to(tmp_path / "real")
    with atomic(tmp_path / "link") as f:
        f.write(b"new")
    assert (tmp_path / "link").is_symlink() and (tmp_path / "real").read_text() == "new"


def test_plot_refuses_a_figure_that_is_a_symlink_into_the_recording(rec):
    before = (rec / "telemetry").read_bytes()
    (rec / "overview.png").symlink_to(rec / "telemetry")
    line = one_line(CliRunner().invoke(main, ["plot", str(rec)]))
    assert line.startswith(f"figure overview.png {rec / 'overview.png'}: is the recording's telemetry")
    assert (rec / "telemetry").read_bytes() == before


def test_reproduce_readme_may_not_be_a_file_of_the_report(tmp_path):
    out = tmp_path / "rep"
    out.mkdir()
    readme = out / "report.md"
    readme.write_text("<!-- pneuctl reproduce: results begin (generated, do not edit by hand) -->\n"
                      "<!-- pneuctl reproduce: results end -->\n")
    line = one_line(CliRunner().invoke(main, ["reproduce", "--out", str(out), "--readme", str(readme), "--overwrite"]))
    assert line == f"--readme {readme}: is the same file as the report's report.md {readme}; give each output a " \
                   f"path of its own"


def test_check_outputs_compares_files_not_names(tmp_path):
    (tmp_path / "a").write_text("x")
    with pytest.raises(ConfigError, match="is in a"):
        check_outputs([("in a", tmp_path / "a")], [("out", tmp_path / "." / "a")])
    check_outputs([("in a", tmp_path / "a")], [("out", tmp_path / "b"), ("out2", tmp_path / "c")])


# --- path arguments that name no file ---------------------------------------------------------


@pytest.mark.parametrize("value, why", [("", "is empty"), ("   ", "holds only whitespace"),
                                        ("a\0b", "holds a NUL character")])
@pytest.mark.parametrize("args, opt", [
    (["run", "--config", SIL_YAML, "--duration", "0.01", "--record", "{}"], "--record"),
    (["sim", SCENARIO, "--duration", "0.01", "--out", "{}"], "--out"),
    (["sim", "{}", "--out", "x"], "SCENARIO"),
    (["reproduce", "--quick", "--out", "{}"], "--out"),
    (["export", "REC", "--csv", "{}"], "--csv"),
    (["export", "REC", "--mat", "{}"], "--mat"),
    (["check-config", "{}"], "FILE"),
    (["demo", "--config", "{}"], "--config"),
])
def test_a_path_that_names_no_file_is_refused_naming_the_option(tmp_path, monkeypatch, value, why, args, opt):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "REC").mkdir()
    args = [value if a == "{}" else a for a in args]
    line = one_line(CliRunner().invoke(main, args))
    assert line.startswith(f"{opt}: the path {why} (got ") and "give a file or directory name" in line
    assert os.listdir(tmp_path) == ["REC"]  # nothing written into the current directory


# --- the recording directory ----------------------------------------------------------------


def test_a_lock_file_that_is_a_symlink_is_never_truncated(tmp_path):
    from pneuctl.recording.directory import LOCK_NAME, RecordingDir

    victim = tmp_path / "precious"
    victim.write_text("keep me")
    d = tmp_path / "rec"
    d.mkdir()
    (d / LOCK_NAME).symlink_to(victim)
    with pytest.raises(ConfigError) as e:
        RecordingDir.open(d)
    assert e.value.lines == [f"{d}: cannot write a recording there (its lock file is a symlink)"]
    assert victim.read_text() == "keep me"


@pytest.mark.parametrize("kind", ["fifo", "lockdir"])
def test_a_recording_directory_that_is_no_directory_or_has_no_lock_file_is_one_line(tmp_path, kind):
    if kind == "fifo":
        where = tmp_path / "pipe"
        os.mkfifo(where)
        why = "exists and is not a directory (a recording needs a directory)"
    else:
        where = tmp_path / "rec"
        (where / ".pneuctl.lock").mkdir(parents=True)
        why = "cannot write a recording there (Is a directory)"
    r = CliRunner().invoke(main, ["sim", SCENARIO, "--duration", "0.01", "--out", str(where)])
    assert one_line(r) == f"{where}: {why}"
