"""A telemetry file's header is checked field by field before anything uses it
(pneuctl.recording.telemetry.header_problem): a corrupt, foreign or other-version header is one
line in `plot` and `export`, never a ZeroDivisionError, KeyError or AttributeError; a recording
cut in the middle of a row (a run killed mid-write) is read up to its last complete row, and
the commands say how many bytes they left out."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from click.testing import CliRunner

from pneuctl.cli import main
from pneuctl.recording.telemetry import MAGIC, load, read_header

REPO = Path(__file__).resolve().parent.parent
SCENARIO = str(REPO / "config" / "scenarios" / "contact-loss.yaml")


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> bytes:
    d = tmp_path_factory.mktemp("rec") / "ok"
    r = CliRunner().invoke(main, ["sim", SCENARIO, "--out", str(d), "--duration", "0.05"])
    assert r.exit_code == 0, r.output
    return (d / "telemetry").read_bytes()


def split(raw: bytes) -> tuple[dict, bytes]:
    n = int.from_bytes(raw[8:16], "little")
    return json.loads(raw[16:16 + n]), raw[16 + n:]


def build(meta, rows: bytes, magic: bytes = MAGIC) -> bytes:
    blob = json.dumps(meta).encode()
    blob += b" " * ((-(16 + len(blob))) % 8)
    return magic + len(blob).to_bytes(8, "little") + blob + rows


def one_line(r) -> str:
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit)), r.exception
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1, r.stderr
    return lines[0]


def _set(meta, path, value):
    *head, last = path
    for k in head:  # "@name": the channel of that name
        meta = next(c for c in meta if c["name"] == k[1:]) if str(k).startswith("@") else meta[k]
    if value is KeyError:
        del meta[last]
    else:
        meta[last] = value


DAMAGES = {  # (path into the header, value; KeyError deletes it) -> what the line says
    "version": ((("format_version",), 2), "format_version 2: this pneuctl reads format_version 1"),
    "version-text": ((("format_version",), "1"), "format_version '1': this pneuctl reads format_version 1"),
    "format": ((("format",), "hdf5"), "format must be 'pneuctl-telemetry' (got 'hdf5')"),
    "no-channels": ((("channels",), KeyError), "(no channel list)"),
    "channels-empty": ((("channels",), []), "(no channel list)"),
    "channel-text": ((("channels", 0), "t"), "channel 0 is text, not an object"),
    "channel-unnamed": ((("channels", 0, "name"), KeyError), "channel 0: name must be an identifier"),
    "channel-name-number": ((("channels", 0, "name"), 7), "channel 0: name must be an identifier"),
    "channel-name-bad": ((("channels", 0, "name"), "a b"), "channel 0: name must be an identifier"),
    "channel-twice": ((("channels", 1, "name"), "t"), "channel 1: name 't' given twice"),
    "dtype-empty-void": ((("channels", 0, "dtype"), "V0"), "channel t: dtype must be one of"),  # row size 0
    "dtype-object": ((("channels", 0, "dtype"), "O"), "channel t: dtype must be one of"),
    "dtype-missing": ((("channels", 0, "dtype"), KeyError), "channel t: dtype must be one of"),
    "unit-number": ((("channels", 0, "unit"), 1), "channel t: unit must be text (got a number)"),
    "state-float": ((("channels", "@state", "dtype"), "<f8"), "channel state: dtype must be an integer one"),
    "states": ((("state_names",), {"x": "IDLE"}), "state_names must map whole numbers to names"),
    "states-list": ((("state_names",), ["IDLE"]), "state_names must map whole numbers to names"),
    "config-list": ((("config",), [1]), "config must be an object (got a list)"),
    "scenario-text": ((("scenario",), "contact-loss"), "scenario must be an object (got text)"),
    "period-negative": ((("period",), -1), "period must be a finite number of seconds > 0 (got -1)"),
    "period-zero": ((("period",), 0), "period must be a finite number of seconds > 0 (got 0)"),
    "period-nan": ((("period",), math.nan), "period must be a finite number of seconds > 0 (got nan)"),
}


@pytest.mark.parametrize("command", ["plot", "export"])
@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_a_damaged_header_field_is_one_line(tmp_path, recording, damage, command):
    (path, value), needle = DAMAGES[damage]
    meta, rows = split(recording)
    _set(meta, path, value)
    d = tmp_path / "bad"
    d.mkdir()
    (d / "telemetry").write_bytes(build(meta, rows))
    args = [command, str(d)] + (["--csv", str(tmp_path / "x.csv")] if command == "export" else [])
    line = one_line(CliRunner().invoke(main, args))
    assert line.startswith(f"{d}: telemetry header is corrupt (") and needle in line, line
    assert not list(d.glob("*.png")) and not (tmp_path / "x.csv").exists()


@pytest.mark.parametrize("name, make, needle", [
    ("json-list", lambda raw: build([1, 2], split(raw)[1]),
     "telemetry header is corrupt (not a JSON object but a list)"),
    ("json-deep", lambda raw: build(json.loads("[" * 50 + "]" * 50), b""), "not a JSON object but a list"),
    ("other-magic", lambda raw: b"PNEUTLM2" + raw[8:],
     "a pneuctl telemetry file of another format (PNEUTLM2); this pneuctl reads PNEUTLM1"),
    ("cut-in-magic", lambda raw: raw[:5], "telemetry file is truncated (5 bytes, not even its header)"),
    ("cut-in-header", lambda raw: raw[:40], "telemetry header is truncated or corrupt (it claims"),
    ("unaligned", lambda raw: raw[:8] + (int.from_bytes(raw[8:16], "little") - 1).to_bytes(8, "little") + raw[16:],
     "does not end on 8 bytes"),
    ("not-utf8", lambda raw: MAGIC + (8).to_bytes(8, "little") + b"\xff" * 8, "telemetry header is corrupt "
                                                                              "(UnicodeDecodeError"),
    ("empty-file", lambda raw: b"", "telemetry file is truncated (0 bytes, not even its header)"),
    ("binary", lambda raw: bytes(range(256)) * 4, "not a pneuctl telemetry file"),
])
def test_a_file_that_is_no_telemetry_of_this_version_is_one_line(tmp_path, recording, name, make, needle):
    d = tmp_path / "bad"
    d.mkdir()
    (d / "telemetry").write_bytes(make(recording))
    for args in (["plot", str(d)], ["export", str(d), "--csv", str(tmp_path / "x.csv")]):
        line = one_line(CliRunner().invoke(main, args))
        assert line.startswith(f"{d}: ") and needle in line, line
    assert not (tmp_path / "x.csv").exists()


def test_a_recording_cut_in_a_row_is_read_up_to_its_last_complete_row(tmp_path, recording):
    meta, rows = split(recording)
    size = sum(int(c["dtype"][2:]) for c in meta["channels"])
    n = len(rows) // size
    d = tmp_path / "cut"
    d.mkdir()
    (d / "telemetry").write_bytes(recording[:len(recording) - size + 5])  # the last row cut after 5 bytes
    tel = load(d)
    assert len(tel["t"]) == n - 1 and tel.ignored_bytes == 5
    r = CliRunner().invoke(main, ["export", str(d), "--csv", str(tmp_path / "x.csv")])
    assert r.exit_code == 0, r.output
    assert f"{tmp_path / 'x.csv'}: {n - 1} rows" in r.stdout
    assert f"{n - 1} complete rows; the 5 bytes of a partial last row are left out" in r.stderr
    assert len((tmp_path / "x.csv").read_text().splitlines()) == n  # header + rows
    r = CliRunner().invoke(main, ["plot", str(d)])
    assert r.exit_code == 0, r.output
    assert (d / "overview.png").exists() and "the 5 bytes of a partial last row" in r.stderr


def test_a_recording_without_the_channels_of_the_figures_is_one_line(tmp_path, recording):
    meta, rows = split(recording)
    names = [c["name"] for c in meta["channels"]]
    i = names.index("rho")
    meta["channels"][i]["name"] = "rho_renamed"
    d = tmp_path / "other"
    d.mkdir()
    (d / "telemetry").write_bytes(build(meta, rows))
    line = one_line(CliRunner().invoke(main, ["plot", str(d)]))
    assert line == f"{d}: not a recording of the control loop: no channel rho (the figures draw them)"


def test_odd_but_valid_header_values_do_not_break_the_figures(tmp_path, recording):
    meta, rows = split(recording)
    meta["scenario"] = {"name": 5, "environment": [1, {"contact_angle": "low"}, {"remove_contact": True, "at": None}]}
    meta["config"] = {"controller": {"tank": [0]}}
    (tmp_path / "telemetry").write_bytes(build(meta, rows))
    (tmp_path / "metrics.json").write_text("[not, json")
    r = CliRunner().invoke(main, ["plot", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "overview.png").exists()


def test_a_telemetry_path_that_is_a_special_file_is_one_line(tmp_path):
    import os

    os.mkfifo(tmp_path / "telemetry")
    line = one_line(CliRunner().invoke(main, ["plot", str(tmp_path)]))
    assert line == f"{tmp_path}: is a named pipe (FIFO), not a telemetry file"
    line = one_line(CliRunner().invoke(main, ["export", "/dev/zero", "--csv", str(tmp_path / "x.csv")]))
    assert line == "/dev/zero: is a character device, not a telemetry file"
    e = tmp_path / "empty"
    e.mkdir()
    line = one_line(CliRunner().invoke(main, ["plot", str(e)]))
    assert line == f"{e}: a directory without a telemetry file: not a recording"
    with pytest.raises(ValueError, match="not a recording"):
        read_header(e)
