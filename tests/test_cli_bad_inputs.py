"""Bad command-line input gets one clear line (never a traceback, never a silently wrong run):
durations, output paths, corrupt and empty recordings, a disk that fills during `pneuctl sim`."""

from __future__ import annotations

import errno
import functools
import json
import os
from pathlib import Path

import pytest
from click.testing import CliRunner

import pneuctl.runtime.session as session_mod
from pneuctl.cli import main
from pneuctl.recording.telemetry import TelemetryWriter

REPO = Path(__file__).resolve().parent.parent
SCENARIO = str(REPO / "config" / "scenarios" / "torque-step.yaml")  # 9 s
SIL_YAML = str(REPO / "config" / "sil.yaml")


def one_error(r, *needles: str) -> str:
    assert r.exit_code in (1, 2), r.output
    assert "Traceback" not in r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    lines = [x for x in r.stderr.splitlines() if x.strip() and x.strip() != "simulating"]
    err = [x for x in lines if not x.startswith(("Usage:", "Try "))]
    assert len(err) == 1, r.stderr
    for n in needles:
        assert n in err[0], (n, err[0])
    return err[0]


@pytest.mark.parametrize("value, needle", [
    ("nan", "must be a finite number of seconds in (0, 604800] (got nan)"),
    ("inf", "must be a finite number of seconds in (0, 604800] (got inf)"),
    ("-1", "must be a finite number of seconds in (0, 604800] (got -1)"),
    ("soon", "must be a number of seconds (got 'soon')"),
    ("1e-9", "--duration: must be at least one cycle, 0.4 ms (got 1e-09 s)"),
    ("100", "--duration: the scenario lasts 9 s; 100 s would run past its end (give at most 9)"),
])
def test_sim_durations(tmp_path, value, needle):
    r = CliRunner().invoke(main, ["sim", SCENARIO, "--out", str(tmp_path / "o"), "--duration", value])
    one_error(r, needle)
    assert not (tmp_path / "o" / "telemetry").exists()


@pytest.mark.parametrize("value, needle", [("nan", "(got nan)"), ("1e-9", "at least one cycle")])
def test_run_durations(tmp_path, value, needle):
    r = CliRunner().invoke(main, ["run", "--config", SIL_YAML, "--duration", value])
    one_error(r, needle)
    assert "stopped by an error" not in r.output


def test_sim_out_under_a_regular_file(tmp_path):
    f = tmp_path / "plain"
    f.write_text("x")
    r = CliRunner().invoke(main, ["sim", SCENARIO, "--out", str(f / "sub"), "--duration", "0.1"])
    one_error(r, str(f / "sub"), "cannot create the recording directory")


def _recording(tmp_path: Path) -> Path:
    d = tmp_path / "ok"
    r = CliRunner().invoke(main, ["sim", SCENARIO, "--out", str(d), "--duration", "0.05"])
    assert r.exit_code == 0, r.output
    return d / "telemetry"


@pytest.mark.parametrize("damage, needle", [
    ("huge", "telemetry header is truncated or corrupt (it claims 9223372036854775807 bytes"),
    ("json", "telemetry header is corrupt (JSONDecodeError"),
    ("empty", "the recording holds no rows yet"),
    ("garbage", "not a pneuctl telemetry file"),
])
@pytest.mark.parametrize("command", ["plot", "export"])
def test_corrupt_or_empty_recordings(tmp_path, damage, needle, command):
    src = _recording(tmp_path).read_bytes()
    n = int.from_bytes(src[8:16], "little")
    d = tmp_path / damage
    d.mkdir()
    data = {"huge": src[:8] + (2 ** 63 - 1).to_bytes(8, "little") + src[16:],
            "json": src[:16] + b"{not json" + src[25:16 + n], "empty": src[:16 + n],
            "garbage": b"hello, not telemetry"}[damage]
    (d / "telemetry").write_bytes(data)
    args = [command, str(d)] + (["--csv", str(tmp_path / "x.csv")] if command == "export" else [])
    line = one_error(CliRunner().invoke(main, args), needle)
    assert line.count(str(d)) == 1  # the path once, not twice
    assert not list(d.glob("*.png")) and not (tmp_path / "x.csv").exists()


class _Full:
    def __init__(self, path, room):
        self.f = open(path, "wb", buffering=0)
        self.room = room

    def write(self, b):
        n = len(memoryview(b))
        if n > self.room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= n
        return self.f.write(b)

    def flush(self):
        pass

    def close(self):
        self.f.close()

    @property
    def closed(self):
        return self.f.closed


def test_sim_onto_a_disk_that_fills_up(tmp_path, monkeypatch):
    monkeypatch.setattr(session_mod, "TelemetryWriter",
                        functools.partial(TelemetryWriter, opener=lambda p: _Full(p, 900_000)))
    out = tmp_path / "o"
    r = CliRunner().invoke(main, ["sim", SCENARIO, "--out", str(out)])
    line = one_error(r, "recording failed", "No space left on device")
    assert line.startswith("pneuctl sim: recording failed: ")
    assert r.exit_code == 1
    ev = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    assert ev[-1]["event"] == "stop" and ev[-1]["reason"].startswith("recording failed")
