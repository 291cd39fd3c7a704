"""Every file pneuctl reads goes through one bounded reader (hal/boundedread.py): special files
never block or stream, sizes are capped per kind, and no message quotes a file's content.
Configs and scenarios (control bytes in YAML), the CAN database (a file that is no DBC, a FIFO,
/dev/zero, a huge file), recordings' events and metrics."""

from __future__ import annotations

import os
import re
import socket
from pathlib import Path

import pytest
from click.testing import CliRunner

from hal.boundedread import UnreadableFile, read_bounded, read_text
from hal.can.config import CanConfig
from hal.can.driver import CanDriver
from hal.can.frames import MAX_DBC_BYTES
from hal.configfile import ConfigError, load_tree
from pneuctl.cli import main
from pneuctl.recording.events import read_events

REPO = Path(__file__).resolve().parent.parent
DBC = REPO / "config" / "can" / "pneuctl.dbc"
SECRET = "s3cr3t-do-not-print"


def written(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def dbc_errors(path) -> dict[str, str]:
    return dict(CanDriver.check_config(CanConfig(dbc=str(path)), 4.0e-4).errors)


# --- the reader ------------------------------------------------------------------------------


@pytest.mark.parametrize("make, reason", [
    (lambda d: d / "absent", "file not found"),
    (lambda d: (d / "sub").mkdir() or d / "sub", "is a directory, not a test file"),
    (lambda d: os.mkfifo(d / "fifo") or d / "fifo", "is a named pipe (FIFO), not a test file"),
    (lambda d: Path("/dev/zero"), "is a character device, not a test file"),
    (lambda d: Path("/dev/null"), "is a character device, not a test file"),
    (lambda d: (d / "loop").symlink_to(d / "loop") or d / "loop", "cannot read (Too many levels of symbolic links)"),
    (lambda d: written(d / "f", b"x") / "below", "cannot read (Not a directory)"),
    (lambda d: d / ("n" * 300), "cannot read (File name too long)"),
    (lambda d: str(d / "a\0b"), "a path must not contain a NUL character"),
])
def test_what_is_not_a_regular_file_is_refused_before_it_is_opened(tmp_path, make, reason):
    with pytest.raises(UnreadableFile) as e:
        read_bounded(make(tmp_path), "test file", 1000)
    assert str(e.value) == reason


def test_a_unix_socket_is_refused(tmp_path):
    s = socket.socket(socket.AF_UNIX)
    try:
        s.bind(str(tmp_path / "sock"))
        with pytest.raises(UnreadableFile, match=r"^is a socket, not a test file$"):
            read_bounded(tmp_path / "sock", "test file", 1000)
    finally:
        s.close()


def test_size_caps_and_decoding(tmp_path):
    f = tmp_path / "f"
    f.write_bytes(b"x" * 1025)
    too_large = r"^1025 bytes is too large for a test file \(at most 1 KiB = 1024 bytes\)$"
    with pytest.raises(UnreadableFile, match=too_large):
        read_bounded(f, "test file", 1024)
    assert read_bounded(f, "test file", 1025) == b"x" * 1025
    f.write_bytes(b"ok\xff")
    with pytest.raises(UnreadableFile, match=r"^not a UTF-8 text file \(byte 2\)$"):
        read_text(f, "test file", 1024)
    f.write_bytes(b"")
    assert read_text(f, "test file", 1024) == ""


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a file whatever its permissions")
def test_an_unreadable_file_is_one_reason(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    f.chmod(0)
    with pytest.raises(UnreadableFile, match=r"^cannot read \(Permission denied\)$"):
        read_bounded(f, "test file", 1000)


# --- YAML: control bytes --------------------------------------------------------------------


@pytest.mark.parametrize("byte, shown", [(b"\x00", r"\x00"), (b"\x07", r"\x07"), (b"\x1b", r"\x1b"),
                                         (b"\x7f", r"\x7f"), ("\u0085\u009f".encode()[2:], r"\x9f")])
def test_a_control_byte_in_yaml_is_one_line_with_line_column_and_the_byte(tmp_path, byte, shown):
    f = tmp_path / "c.yaml"
    f.write_bytes(b"driver: sil\nloop:\n  period: 4.0e-4 " + byte + b"\n")
    with pytest.raises(ConfigError) as e:
        load_tree(f)
    (line,) = e.value.lines
    assert line.startswith(f"{f}: line 3, column 18: the character {shown} is not allowed in YAML text")
    assert byte.decode() not in line


def test_check_config_of_a_yaml_with_control_bytes_is_no_traceback(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_bytes(b"extends: " + str(REPO / "config" / "sil.yaml").encode() + b"\nname: \x1b[2Jx\n")
    r = CliRunner().invoke(main, ["check-config", str(f)])
    assert r.exit_code == 2
    assert "Traceback" not in r.output and "\x1b" not in r.output
    (line,) = r.stderr.splitlines()
    assert line.startswith(f"{f}: line 2, column 7: the character \\x1b is not allowed")


@pytest.mark.parametrize("extends", [False, True])
def test_a_loop_of_symlinks_as_a_config_is_one_line(tmp_path, extends):
    (tmp_path / "a.yaml").symlink_to(tmp_path / "b.yaml")
    (tmp_path / "b.yaml").symlink_to(tmp_path / "a.yaml")
    named = tmp_path / "a.yaml"
    if extends:  # the loop is a base the config names
        named = tmp_path / "c.yaml"
        named.write_text("extends: a.yaml\n")
    r = CliRunner().invoke(main, ["check-config", str(named)])
    assert r.exit_code == 2 and (r.exception is None or isinstance(r.exception, SystemExit)), r.exception
    (line,) = r.stderr.splitlines()
    assert "Too many levels of symbolic links" in line and "Traceback" not in r.output, line


# --- the CAN database -----------------------------------------------------------------------


def test_a_file_that_is_no_dbc_is_named_by_line_and_column_never_quoted(tmp_path):
    f = tmp_path / "passwd"
    f.write_text(f"root:x:0:0:{SECRET}:/root:/bin/bash\n")
    err = dbc_errors(f)["dbc"]
    assert re.fullmatch(rf"{re.escape(str(f))}: line 1, column \d+: not a valid DBC file \(a syntax error\)", err)
    f.write_text(DBC.read_text() + f"\n{SECRET} garbage\n")
    err = dbc_errors(f)["dbc"]
    assert SECRET not in err and err.endswith("not a valid DBC file (a syntax error)")
    assert f": line {DBC.read_text().count(chr(10)) + 2}, column 1:" in err


def test_etc_passwd_as_dbc_prints_nothing_of_it():
    err = dbc_errors("/etc/passwd")["dbc"]
    assert err.startswith("/etc/passwd: line 1, column ") and "root" not in err


@pytest.mark.parametrize("make, reason", [
    (lambda d: os.mkfifo(d / "x.dbc") or d / "x.dbc", "is a named pipe (FIFO), not a DBC file"),
    (lambda d: Path("/dev/zero"), "is a character device, not a DBC file"),
    (lambda d: (d / "x.dbc").mkdir() or d / "x.dbc", "is a directory, not a DBC file"),
    (lambda d: d / "absent.dbc", "file not found (a relative path is read from the config/ directory)"),
    (lambda d: written(d / "x.dbc", b""), "line 1, column 1: not a valid DBC file (a syntax error)"),
    (lambda d: written(d / "x.dbc", b"\x81\x8d\x8f\x90\x9d"), "not a valid DBC file (byte 0 is not text)"),
])
def test_special_empty_and_binary_dbc_files_are_one_line(tmp_path, make, reason):
    path = make(tmp_path)
    err = dbc_errors(path)["dbc"]
    assert err == f"{path}: {reason}"


def test_a_huge_dbc_is_refused_before_it_is_parsed(tmp_path):
    f = tmp_path / "big.dbc"
    with open(f, "wb") as out:
        out.truncate(60 << 20)  # 60 MB (sparse): parsing one took over a minute
    err = dbc_errors(f)["dbc"]
    assert err == f"{f}: {60 << 20} bytes is too large for a DBC file (at most 512 KiB = {MAX_DBC_BYTES} bytes)"


def test_check_config_with_a_secret_file_as_dbc(tmp_path):
    secret = tmp_path / "key"
    secret.write_text(f"{SECRET}\n")
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"extends: {REPO / 'config' / 'can-sil.yaml'}\ncan:\n  dbc: {secret}\n")
    r = CliRunner().invoke(main, ["check-config", str(cfg)])
    assert r.exit_code == 2 and SECRET not in r.output
    shown = rf"{re.escape(str(secret))}: line 1, column \d+: not a valid DBC file \(a syntax error\)"
    assert re.search(shown, r.stderr)


# --- a recording's events --------------------------------------------------------------------


def test_events_with_broken_lines_keep_the_events_only(tmp_path):
    (tmp_path / "events.jsonl").write_bytes(b'{"event": "start", "t": 0}\n5\n[1]\n{"no": "event"}\n\xff\xfe\n'
                                            b'{"event": "stop", "t": 1}\n{"event": "par')
    assert [e["event"] for e in read_events(tmp_path)] == ["start", "stop"]


def test_events_that_are_a_fifo_are_refused_without_blocking(tmp_path):
    os.mkfifo(tmp_path / "events.jsonl")
    with pytest.raises(UnreadableFile, match="named pipe"):
        read_events(tmp_path)
