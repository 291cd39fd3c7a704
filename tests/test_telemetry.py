"""Telemetry recordings (docs/design.md, "Telemetry file format") and the `pneuctl sim`
command that writes them."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import pneuctl
from pneuctl.cli import main
from pneuctl.control.supervisor import STATE_NAMES, State
from pneuctl.recording.telemetry import FILE_NAME, MAGIC, TelemetryWriter, dtype_of, load, read_header
from pneuctl.runtime.channels import channels

REPO = Path(__file__).resolve().parent.parent
CHANNELS = channels(ground_truth=True)
Ts = 4.0e-4


def random_rows(n: int, seed: int = 3) -> list[tuple]:
    rng = np.random.default_rng(seed)
    rows = []
    for _k in range(n):
        row = []
        for c in CHANNELS:
            if c.dtype == "i1":
                row.append(int(rng.integers(-128, 128)))
            elif c.dtype == "u1":
                row.append(int(rng.integers(0, 256)))
            elif c.dtype == "i4":
                row.append(int(rng.integers(-2 ** 31, 2 ** 31)))
            elif c.dtype == "i8":
                row.append(int(rng.integers(-2 ** 62, 2 ** 62)))
            else:
                row.append(float(rng.normal() * 10.0 ** rng.integers(-8, 6)))
        rows.append(tuple(row))
    return rows


def write(path: Path, rows: list[tuple], batch: int = 7, meta: dict | None = None) -> TelemetryWriter:
    meta = meta or {"kind": "test", "state_names": STATE_NAMES, "config": {"controller": {"tank": {"lower": 0.001}}},
                    "pneuctl_version": pneuctl.__version__, "period": Ts}
    w = TelemetryWriter(path, CHANNELS, meta, batch=batch)
    for r in rows:
        w.append(r)
    w.close()
    return w


def test_roundtrip_all_channels_and_dtypes(tmp_path):
    rows = random_rows(53)  # not a multiple of the batch: the last partial batch is written on close
    p = tmp_path / "rec" / FILE_NAME
    w = write(p, rows)
    assert w.rows == 53
    tel = load(p)
    assert list(tel) == [c.name for c in CHANNELS]
    expected = np.array(rows, dtype=dtype_of(CHANNELS))
    for c in CHANNELS:
        assert tel[c.name].dtype == np.dtype("<" + c.dtype), c.name
        assert np.array_equal(tel[c.name], expected[c.name]), c.name  # bit-exact floats and ints
    # the directory is as good as the file
    tel2 = load(tmp_path / "rec")
    assert all(np.array_equal(tel2[k], tel[k]) for k in tel)


def test_header(tmp_path):
    p = tmp_path / FILE_NAME
    write(p, random_rows(3))
    raw = p.read_bytes()
    assert raw[:8] == MAGIC
    meta, offset = read_header(p)
    assert offset % 8 == 0  # rows start aligned
    assert (len(raw) - offset) == 3 * dtype_of(CHANNELS).itemsize
    tel = load(p)
    assert tel.meta["format"] == "pneuctl-telemetry" and tel.meta["format_version"] == 1
    assert tel.meta["pneuctl_version"] == pneuctl.__version__
    assert tel.state_names == {s: n for s, n in STATE_NAMES.items()}
    assert tel.state_names[1] == "CONTACT"
    assert tel.meta["config"]["controller"]["tank"]["lower"] == 0.001
    assert tel.units()["tau_ext_hat"] == "N m" and tel.units()["p11"] == "Pa"
    names = [c["name"] for c in tel.meta["channels"]]
    assert names == [c.name for c in CHANNELS]
    assert "created" in tel.meta


def test_partial_last_row_is_dropped(tmp_path):
    rows = random_rows(40)
    p = tmp_path / FILE_NAME
    write(p, rows)
    size = p.stat().st_size
    item = dtype_of(CHANNELS).itemsize
    os.truncate(p, size - item // 2)  # a crash in the middle of writing row 40
    tel = load(p)
    assert len(tel["t"]) == 39
    expected = np.array(rows[:39], dtype=dtype_of(CHANNELS))
    for c in CHANNELS:
        assert np.array_equal(tel[c.name], expected[c.name])
    os.truncate(p, size - 39 * item - 1)  # one byte short of the first row
    assert len(load(p)["t"]) == 0


def test_rows_reach_the_file_in_batches_before_close(tmp_path):
    """A crash loses at most the batch in flight: whole batches are on disk already."""
    p = tmp_path / FILE_NAME
    rows = random_rows(25)
    w = TelemetryWriter(p, CHANNELS, {"state_names": STATE_NAMES}, batch=10)
    for r in rows:
        w.append(r)
    assert len(load(p)["t"]) == 20  # two full batches, without close or flush
    w.close()
    assert len(load(p)["t"]) == 25


@pytest.mark.parametrize("content", [b"", b"hello world, not telemetry at all", b"PNEUTLM1\x00",
                                     json.dumps({"channels": []}).encode()])
def test_non_telemetry_file_is_a_clear_error(tmp_path, content):
    p = tmp_path / "x.bin"
    p.write_bytes(content)
    with pytest.raises(ValueError, match="telemetry"):
        load(p)


def test_truncated_header_is_a_clear_error(tmp_path):
    p = tmp_path / FILE_NAME
    write(p, random_rows(2))
    os.truncate(p, 40)
    with pytest.raises(ValueError, match="header is truncated"):
        load(p)


# --- pneuctl sim ----------------------------------------------------------------------------


@pytest.fixture(scope="session")
def sim_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "run"
    r = CliRunner().invoke(main, ["sim", str(REPO / "config" / "scenarios" / "contact-loss.yaml"),
                                  "--out", str(out), "--plot", "--duration", "4.2"])
    return r, out


def test_sim_writes_recording_metrics_events_and_figures(sim_run):
    r, out = sim_run
    assert r.exit_code == 0, r.output
    assert "real-time factor:" in r.stdout
    tel = load(out)
    assert len(tel["t"]) == int(round(4.2 / Ts)) + 1  # and the exit path's row
    assert tel["state"][-1] == State.STOPPED
    tel = tel.cycles()
    assert len(tel["t"]) == int(round(4.2 / Ts))
    assert tel.meta["kind"] == "sim" and tel.meta["scenario"]["name"] == "contact-loss"
    assert tel.meta["config"]["controller"]["impedance"]["stiffness"] == 0.25  # the scenario's overrides
    assert "tau_contact" in tel  # SIL ground truth recorded
    m = json.loads((out / "metrics.json").read_text())
    assert m["scenario"] == "contact-loss" and m["cycles"] == len(tel["t"])
    assert m["tank_balance_error_J"] < 1e-14
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert events[0]["event"] == "contact placed" and events[-1]["event"] == "stop"
    assert any(e["event"] == "transition" and e["to"] == "CONTACT" for e in events)
    assert [e["t"] for e in events] == sorted(e["t"] for e in events)
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["forces.png", "overview.png", "torque.png"]
    for p in out.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
        assert f"figure: {p}" in r.stdout
    assert "TRACKING -> CONTACT" in r.stdout


def bad_scenario(tmp_path: Path, **extra) -> Path:
    doc = {"name": "bad", "config": str(REPO / "config" / "sil.yaml"), "duration": 1.0, **extra}
    import yaml

    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


@pytest.mark.parametrize("extra,needle", [
    ({"colour": "red"}, "colour"),
    ({"commands": [{"at": 0.5, "command": "set torque lots"}]}, "lots"),
    ({"commands": [{"at": 0.5, "command": "make coffee"}]}, "make coffee"),
    ({"trajectory": {"segments": [{"move_to": 0.3}]}}, "duration"),
], ids=["unknown-key", "bad-number", "unknown-command", "move-without-duration"])
def test_bad_scenario_is_one_line_and_exit_2(tmp_path, extra, needle):
    f = bad_scenario(tmp_path, **extra)
    r = CliRunner().invoke(main, ["sim", str(f), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2
    assert "Traceback" not in r.output and "Traceback" not in r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    assert needle in lines[0] and "bad.yaml" in lines[0]
    assert not (tmp_path / "out" / FILE_NAME).exists()  # nothing ran
