"""Recordings into formats people analyse in: CSV, MATLAB .mat (v5), Parquet (pandas, polars,
pyarrow, DuckDB) and HDF5 (h5py, MATLAB's h5read, HDFView), each with the units, the state
names and the events.

An export never writes over the recording it reads, nor one output over the other
(`check_export`), and writes each file whole or not at all (pneuctl.recording.outputs).
`select` cuts a recording to some channels and a time window first (`--channels`,
`--from`, `--to`), the same for every format.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np

from hal.configfile import ConfigError
from pneuctl.recording.directory import recording_inputs
from pneuctl.recording.outputs import Named, atomic, check_outputs
from pneuctl.recording.telemetry import Telemetry, load


def check_export(recording: str | os.PathLike[str], outputs: list[Named]) -> None:
    """ConfigError (one line) when an output would name a file of the recording, or another output."""
    check_outputs(recording_inputs(recording), outputs)


def to_csv(recording: str | Path | Telemetry, out: str | Path, what: str = "--csv") -> int:
    """One column per channel, a header line `name [unit]`, and the state by name in a last
    column `state_name`; returns the number of rows."""
    tel = recording if isinstance(recording, Telemetry) else load(recording)
    units = tel.units()
    names = list(tel)
    cols = np.column_stack([tel[n].astype(np.float64) for n in names]) if names else np.zeros((0, 0))
    fmt = ["%d" if tel[n].dtype.kind in "iu" else "%.9g" for n in names]
    header = ",".join(f"{n} [{units.get(n, '')}]" if units.get(n) else n for n in names)
    states = _state_names(tel)
    with atomic(out, what) as f:
        text = io.TextIOWrapper(f, encoding="utf-8", newline="")
        if states is None:
            np.savetxt(text, cols, delimiter=",", header=header, comments="", fmt=fmt)
        else:
            body = io.StringIO()
            np.savetxt(body, cols, delimiter=",", fmt=fmt)
            text.write(header + ",state_name\n")
            for line, name in zip(body.getvalue().splitlines(), states):
                text.write(f"{line},{name}\n")
        text.flush()
        text.detach()
    return len(cols)


def to_mat(recording: str | Path | Telemetry, out: str | Path, what: str = "--mat") -> int:
    """A MATLAB v5 .mat file: one variable per channel (column vectors), plus `units` and
    `state_names` structs and the config as a JSON string; `load('run.mat')` in MATLAB."""
    from scipy.io import savemat

    tel = recording if isinstance(recording, Telemetry) else load(recording)
    data = {n: tel[n].reshape(-1, 1) for n in tel}
    data["units"] = {n: u for n, u in tel.units().items()}
    data["state_names"] = {f"s{k}": v for k, v in tel.state_names.items()}
    data["config_json"] = json.dumps(tel.meta.get("config", {}))
    with atomic(out, what) as f:  # a file object: savemat given a name would append .mat to it
        savemat(f, data, do_compression=True, oned_as="column")
    return len(next(iter(tel.values()))) if tel else 0


def select(tel: Telemetry, channels: list[str] | None = None, t_from: float | None = None,
           t_to: float | None = None) -> Telemetry:
    """The recording cut to `channels` (t always kept first) and to the rows with
    t_from <= t <= t_to; ConfigError (one line) for an unknown channel or an empty window."""
    names = list(tel)
    if channels:
        unknown = [c for c in channels if c not in tel]
        if unknown:
            shown = ", ".join(names[:12]) + (f", ... ({len(names)} in all)" if len(names) > 12 else "")
            raise ConfigError(f"--channels: no channel {unknown[0]!r} in this recording (it has {shown})")
        asked = list(dict.fromkeys(channels))  # in the order given, each once
        names = ["t"] + [c for c in asked if c != "t"] if "t" in tel else asked
    keep = np.ones(len(tel["t"]) if "t" in tel else len(next(iter(tel.values()))), dtype=bool)
    if "t" in tel and (t_from is not None or t_to is not None):
        t = tel["t"]
        lo = -np.inf if t_from is None else t_from
        hi = np.inf if t_to is None else t_to
        if lo > hi:
            raise ConfigError(f"--from {lo:g} s is after --to {hi:g} s")
        keep = (t >= lo) & (t <= hi)
        if not keep.any():
            raise ConfigError(f"--from/--to: no row between {lo:g} and {hi:g} s (the recording spans "
                              f"{t[0]:g} .. {t[-1]:g} s)")
    out = Telemetry({n: tel[n][keep] for n in names})
    out.meta = dict(tel.meta, channels=[c for c in tel.meta["channels"] if c["name"] in out])
    out.ignored_bytes = tel.ignored_bytes
    return out


def events_between(events: list[dict], t_from: float | None = None, t_to: float | None = None) -> list[dict]:
    """The events of the window `select` cuts the telemetry to (an event without a time is kept)."""
    lo = -np.inf if t_from is None else t_from
    hi = np.inf if t_to is None else t_to
    return [e for e in events if not isinstance(e.get("t"), (int, float)) or lo <= e["t"] <= hi]


def _state_names(tel: Telemetry) -> np.ndarray | None:
    if "state" not in tel:
        return None
    names = tel.state_names
    return np.array([names.get(int(v), str(int(v))) for v in tel["state"]], dtype=object)


def _events_table(events: list[dict]) -> tuple[list[float], list[str], list[str]]:
    """(t, event name, the rest as JSON) of each event: one row per event whatever its fields."""
    t, name, detail = [], [], []
    for e in events:
        rest = {k: v for k, v in e.items() if k not in ("t", "event")}
        tv = e.get("t")
        t.append(float(tv) if isinstance(tv, (int, float)) and not isinstance(tv, bool) else float("nan"))
        name.append(str(e.get("event", "")))
        detail.append(json.dumps(rest, default=str, sort_keys=True))
    return t, name, detail


def to_parquet(tel: Telemetry, events: list[dict], out: str | Path, what: str = "--parquet") -> int:
    """One column per channel in its own dtype, `state_name` beside `state` (dictionary
    encoded), each column's unit and description in its field metadata, and in the schema's
    metadata (key `pneuctl`): units, state names, the config and the events; returns the rows.
    pandas: `pd.read_parquet(f)`; units: `pyarrow.parquet.read_schema(f).field('q').metadata`."""
    pa, pq = _pyarrow()
    desc = {c["name"]: c for c in tel.meta["channels"]}
    fields, arrays = [], []
    for n in tel:
        meta = {b"unit": desc[n].get("unit", "").encode(), b"description": desc[n].get("description", "").encode()}
        arr = pa.array(tel[n])
        fields.append(pa.field(n, arr.type, metadata=meta))
        arrays.append(arr)
        if n == "state":
            names = pa.array(_state_names(tel), type=pa.string()).dictionary_encode()
            fields.append(pa.field("state_name", names.type, metadata={b"description": b"the state by name"}))
            arrays.append(names)
    extra = {"units": tel.units(), "state_names": {str(k): v for k, v in tel.state_names.items()},
             "config": tel.meta.get("config"), "period": tel.meta.get("period"), "events": events}
    schema = pa.schema(fields, metadata={b"pneuctl": json.dumps(extra, default=str).encode()})
    table = pa.Table.from_arrays(arrays, schema=schema)
    with atomic(out, what) as f:
        pq.write_table(table, f, compression="zstd")
    return table.num_rows


def to_hdf5(tel: Telemetry, events: list[dict], out: str | Path, what: str = "--hdf5") -> int:
    """/channels/NAME: one dataset per channel with `unit` and `description` attributes
    (/channels/state_name beside state); /events: a table (t, event, detail as JSON); the root's
    attributes hold the config (JSON), the period and the state names; returns the rows.
    MATLAB: `h5read('run.h5', '/channels/q')`; Python: `h5py.File('run.h5')['channels/q'][:]`."""
    h5py = _h5py()
    desc = {c["name"]: c for c in tel.meta["channels"]}
    buf = io.BytesIO()  # HDF5 needs a file it can seek and read back: built in memory, then written whole
    with h5py.File(buf, "w") as h:
        h.attrs["format"] = "pneuctl-recording"
        h.attrs["config_json"] = json.dumps(tel.meta.get("config", {}), default=str)
        h.attrs["state_names_json"] = json.dumps({str(k): v for k, v in tel.state_names.items()})
        if tel.meta.get("period") is not None:
            h.attrs["period"] = float(tel.meta["period"])
        g = h.create_group("channels")
        for n in tel:
            d = g.create_dataset(n, data=tel[n], compression="gzip", compression_opts=4, shuffle=True)
            d.attrs["unit"] = desc[n].get("unit", "")
            d.attrs["description"] = desc[n].get("description", "")
        names = _state_names(tel)
        if names is not None:
            d = g.create_dataset("state_name", data=names.astype(str).astype(object), dtype=h5py.string_dtype())
            d.attrs["description"] = "the state by name"
        t, name, detail = _events_table(events)
        rows = np.empty(len(t), dtype=[("t", "<f8"), ("event", h5py.string_dtype()), ("detail", h5py.string_dtype())])
        rows["t"], rows["event"], rows["detail"] = t, name, detail
        ev = h.create_dataset("events", data=rows)
        ev.attrs["description"] = "the run's events: t [s], event, the event's other fields as JSON"
    with atomic(out, what) as f:
        f.write(buf.getbuffer())
    return len(next(iter(tel.values()))) if tel else 0


def events_csv(events: list[dict], out: str | Path, what: str = "--csv") -> int:
    """The events beside a CSV export: t, event, the rest as JSON; returns the rows."""
    import csv

    t, name, detail = _events_table(events)
    with atomic(out, what) as f:
        text = io.TextIOWrapper(f, encoding="utf-8", newline="")
        w = csv.writer(text)
        w.writerow(["t [s]", "event", "detail"])
        w.writerows(zip((f"{x:.9g}" for x in t), name, detail))
        text.flush()
        text.detach()
    return len(t)


def events_path(csv_file: str | Path) -> Path:
    """Where a CSV export's events go: `run.csv` -> `run.events.csv`."""
    p = Path(csv_file)
    return p.with_name((p.stem if p.suffix.lower() == ".csv" else p.name) + ".events.csv")


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ConfigError("--parquet: needs the pyarrow package: pip install 'pneuctl[formats]'") from None
    return pa, pq


def _h5py():
    try:
        import h5py
    except ImportError:
        raise ConfigError("--hdf5: needs the h5py package: pip install 'pneuctl[formats]'") from None
    return h5py
