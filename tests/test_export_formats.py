"""`pneuctl export` into Parquet, HDF5 and CSV (with its events file), each read back by the
format's own reader (pyarrow.parquet, h5py, the csv module) and compared channel by channel,
dtype and unit included, with the recording; `--channels/--from/--to` cut every format alike."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from pneuctl.cli import main
from pneuctl.recording.events import read_events
from pneuctl.recording.telemetry import load

REPO = Path(__file__).resolve().parent.parent
SCENARIO = str(REPO / "config" / "scenarios" / "fault-reset.yaml")  # a fault, a refused and a clearing reset


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("export") / "rec"
    r = CliRunner().invoke(main, ["sim", SCENARIO, "--out", str(d), "--duration", "2.2"])
    assert r.exit_code == 0, r.output
    return d


def export(rec: Path, *args: str):
    return CliRunner().invoke(main, ["export", str(rec), *args])


def test_parquet_holds_every_channel_its_unit_the_state_names_and_the_events(rec, tmp_path):
    r = export(rec, "--parquet", str(tmp_path / "r.parquet"))
    assert r.exit_code == 0, r.output
    tel, events = load(rec), read_events(rec)
    table = pq.read_table(tmp_path / "r.parquet")
    names = [n for n in table.column_names if n != "state_name"]
    assert names == list(tel)
    for n in names:
        col = table.column(n).to_numpy()
        assert col.dtype == tel[n].dtype and np.array_equal(col, tel[n], equal_nan=tel[n].dtype.kind == "f"), n
        assert table.schema.field(n).metadata[b"unit"].decode() == tel.units()[n]
    states = tel.state_names
    assert table.column("state_name").to_pylist() == [states[int(s)] for s in tel["state"]]
    assert {"TRACKING", "FAULT"} <= set(table.column("state_name").to_pylist())
    meta = json.loads(table.schema.metadata[b"pneuctl"])
    assert meta["events"] == json.loads(json.dumps(events, default=str)) and meta["units"] == tel.units()
    assert [e["event"] for e in meta["events"]].count("fault") == 1


def test_hdf5_holds_a_dataset_per_channel_with_its_unit_and_the_events_as_a_table(rec, tmp_path):
    r = export(rec, "--hdf5", str(tmp_path / "r.h5"))
    assert r.exit_code == 0, r.output
    tel, events = load(rec), read_events(rec)
    with h5py.File(tmp_path / "r.h5", "r") as h:
        g = h["channels"]
        assert set(g) == set(tel) | {"state_name"}
        for n in tel:
            assert g[n].dtype == tel[n].dtype and np.array_equal(g[n][:], tel[n], equal_nan=tel[n].dtype.kind == "f")
            assert g[n].attrs["unit"] == tel.units()[n]
        assert [s.decode() for s in g["state_name"][:3]] == [tel.state_names[int(s)] for s in tel["state"][:3]]
        ev = h["events"][:]
        assert [e.decode() for e in ev["event"]] == [e["event"] for e in events]
        assert np.allclose(ev["t"], [e["t"] for e in events])
        assert json.loads(h.attrs["config_json"])["driver"] == "sil" and h.attrs["period"] == tel.meta["period"]


def test_csv_has_the_state_by_name_and_the_events_beside_it(rec, tmp_path):
    r = export(rec, "--csv", str(tmp_path / "r.csv"))
    assert r.exit_code == 0, r.output
    tel, events = load(rec), read_events(rec)
    with open(tmp_path / "r.csv", newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    assert head[-1] == "state_name" and head[0] == "t [s]" and len(body) == len(tel["t"])
    assert [b[-1] for b in body[:3]] == [tel.state_names[int(s)] for s in tel["state"][:3]]
    q = head.index("q [rad]")
    assert np.allclose([float(b[q]) for b in body], tel["q"], rtol=1e-8, atol=1e-12)
    with open(tmp_path / "r.events.csv", newline="") as f:
        ev = list(csv.DictReader(f))
    assert [e["event"] for e in ev] == [e["event"] for e in events]
    assert json.loads(ev[0]["detail"]) == {k: v for k, v in events[0].items() if k not in ("t", "event")}


def test_channels_and_a_time_window_cut_every_format_alike(rec, tmp_path):
    r = export(rec, "--parquet", str(tmp_path / "w.parquet"), "--hdf5", str(tmp_path / "w.h5"),
               "--channels", "q,p11,state", "--from", "0.7", "--to", "1.5")
    assert r.exit_code == 0, r.output
    tel = load(rec)
    keep = (tel["t"] >= 0.7) & (tel["t"] <= 1.5)
    table = pq.read_table(tmp_path / "w.parquet")
    assert table.column_names == ["t", "q", "p11", "state", "state_name"]
    assert np.array_equal(table.column("p11").to_numpy(), tel["p11"][keep])
    with h5py.File(tmp_path / "w.h5", "r") as h:
        assert set(h["channels"]) == {"t", "q", "p11", "state", "state_name"}
        assert np.array_equal(h["channels/t"][:], tel["t"][keep])
        assert all(0.7 <= t <= 1.5 for t in h["events"]["t"])
    events = json.loads(table.schema.metadata[b"pneuctl"])["events"]
    assert events and all(0.7 <= e["t"] <= 1.5 for e in events)  # the fault at 0.8 s, the resets


@pytest.mark.parametrize("args, line", [
    (["--channels", "q,qq"], "--channels: no channel 'qq' in this recording (it has t, state, q,"),
    (["--channels", " , "], "--channels: give channel names"),
    (["--from", "9", "--to", "10"], "--from/--to: no row between 9 and 10 s (the recording spans 0 .. "),
    (["--from", "2", "--to", "1"], "--from 2 s is after --to 1 s"),
    (["--from", "nan"], "--from"),
])
def test_a_bad_selection_is_one_line_and_writes_nothing(rec, tmp_path, args, line):
    out = tmp_path / "x.parquet"
    r = export(rec, "--parquet", str(out), *args)
    assert r.exit_code == 2 and "Traceback" not in r.output
    errs = [x for x in r.stderr.splitlines() if x.strip() and not x.startswith(("Usage:", "Try "))]
    assert len(errs) == 1 and line in errs[0], r.stderr
    assert not out.exists()


def test_the_csv_events_file_is_an_output_like_the_others(rec, tmp_path):
    r = export(rec, "--csv", str(tmp_path / "x.csv"), "--parquet", str(tmp_path / "x.events.csv"))
    assert r.exit_code == 2
    assert "--csv (its events)" in r.stderr and not (tmp_path / "x.csv").exists()


def test_mcap_holds_every_channel_by_topic_with_units_the_states_and_the_events_as_logs(rec, tmp_path):
    from mcap.reader import make_reader

    from pneuctl.recording.mcap_export import topics_of

    r = export(rec, "--mcap", str(tmp_path / "r.mcap"))
    assert r.exit_code == 0, r.output
    tel, events = load(rec), read_events(rec)
    got: dict[str, dict[str, list]] = {}
    logs: dict[str, list[dict]] = {"/events": [], "/commands": []}
    units: dict[str, dict] = {}
    with open(tmp_path / "r.mcap", "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            msg = json.loads(message.data)
            if channel.topic in logs:
                assert schema.name == "foxglove.Log"
                logs[channel.topic].append(msg)
                continue
            units[channel.topic] = json.loads(channel.metadata.get("units", "{}"))
            assert message.log_time == round(msg["t"] * 1e9)
            for k, v in msg.items():
                got.setdefault(channel.topic, {}).setdefault(k, []).append(v)
    topics = topics_of(tel)
    assert set(got) == set(topics) | {"/state"}
    for topic, chans in topics.items():
        assert units[topic] == {c: tel.units()[c] for c in chans}
        for c in chans:  # JSON numbers read back to the same float; NaN is null
            want = [None if isinstance(v, float) and v != v else v for v in tel[c].tolist()]
            assert got[topic][c] == want, (topic, c)
    assert got["/state"]["name"] == [tel.state_names[int(s)] for s in tel["state"]]
    commands = [e for e in events if e["event"] == "command"]
    assert len(logs["/commands"]) == len(commands) == 2 and len(logs["/events"]) == len(events) - 2
    assert [m["name"] for m in logs["/events"]] == [e["event"] for e in events if e["event"] != "command"]
    fault = next(m for m in logs["/events"] if m["name"] == "fault")
    assert fault["level"] == 3 and "pressure_range" in fault["message"]  # a warning, with the fault's kind
