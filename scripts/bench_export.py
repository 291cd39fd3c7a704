#!/usr/bin/env python3
"""Sizes and write speeds of `pneuctl export` for a long recording (default 120 s of torque
control at 2.5 kHz: 300k rows of ~50 channels), each format against the recording's own
telemetry file and a raw numpy dump of the same arrays (the reference, measured in the same
run). Writes alternate between the formats, so host noise lands on all of them alike.

    .venv/bin/python scripts/bench_export.py [--seconds 120] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="length of the recording, s")
    ap.add_argument("--repeats", type=int, default=3, help="writes of each format")
    args = ap.parse_args()

    from click.testing import CliRunner

    from pneuctl.cli import main as cli
    from pneuctl.recording.events import read_events
    from pneuctl.recording.export import events_csv, events_path, to_csv, to_hdf5, to_mat, to_parquet
    from pneuctl.recording.mcap_export import to_mcap
    from pneuctl.recording.telemetry import load

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        sc = {"name": "export-bench", "config": str(ROOT / "config" / "sil.yaml"), "duration": args.seconds,
              "seed": 1, "overrides": {"sil": {"contact": {"enabled": True}}},
              "trajectory": {"start": 0.0, "segments": [{"move_to": -0.8, "duration": 0.5}]},
              "torque": {"offset": 0.2, "amplitude": 0.1, "frequency": 2.0}}
        (tmp / "s.yaml").write_text(json.dumps(sc))
        t0 = time.perf_counter()
        r = CliRunner().invoke(cli, ["sim", str(tmp / "s.yaml"), "--out", str(tmp / "rec")])
        if r.exit_code != 0:
            raise SystemExit(f"sim failed: {r.output[-400:]}")
        print(f"recording: {args.seconds:g} s simulated in {time.perf_counter() - t0:.1f} s")
        tel, events = load(tmp / "rec"), read_events(tmp / "rec")
        rows, chans = len(tel["t"]), len(tel)
        raw = (tmp / "rec" / "telemetry").stat().st_size
        print(f"{rows} rows x {chans} channels, {len(events)} events; telemetry file {raw / 1e6:.1f} MB")

        def csv_both(t, e, out):
            to_csv(t, out)
            events_csv(e, events_path(out))

        writers = {
            "numpy .npz (reference)": lambda t, e, out: np.savez(out, **t),
            "csv": csv_both,
            "mat": lambda t, e, out: to_mat(t, out),
            "parquet": lambda t, e, out: to_parquet(t, e, out),
            "hdf5": lambda t, e, out: to_hdf5(t, e, out),
            "mcap": lambda t, e, out: to_mcap(t, e, out),
        }
        suffix = {"numpy .npz (reference)": ".npz", "csv": ".csv", "mat": ".mat", "parquet": ".parquet",
                  "hdf5": ".h5", "mcap": ".mcap"}
        times: dict[str, list[float]] = {k: [] for k in writers}
        sizes: dict[str, int] = {}
        for _ in range(args.repeats):
            for name, write in writers.items():  # alternating: one of each per round
                out = tmp / f"out{suffix[name]}"
                t0 = time.perf_counter()
                write(tel, events, out)
                times[name].append(time.perf_counter() - t0)
                sizes[name] = out.stat().st_size + (events_path(out).stat().st_size if name == "csv" else 0)
        ref = statistics.median(times["numpy .npz (reference)"])
        print(f"\n{'format':<24} {'size MB':>8} {'vs telemetry':>12} {'write s (median)':>17} {'max':>7} "
              f"{'MB/s':>7} {'time / reference':>17}")
        for name in writers:
            med = statistics.median(times[name])
            print(f"{name:<24} {sizes[name] / 1e6:8.1f} {sizes[name] / raw:12.2f} {med:17.2f} "
                  f"{max(times[name]):7.2f} {raw / 1e6 / med:7.1f} {med / ref:17.1f}")


if __name__ == "__main__":
    main()
