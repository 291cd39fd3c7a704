"""Recordings into formats people analyse in: CSV, MATLAB .mat (v5), and a header summary.

An export never writes over the recording it reads, nor one output over the other
(`check_export`), and writes each file whole or not at all (pneuctl.recording.outputs).
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np

from pneuctl.recording.directory import recording_inputs
from pneuctl.recording.outputs import Named, atomic, check_outputs
from pneuctl.recording.telemetry import Telemetry, load


def check_export(recording: str | os.PathLike[str], outputs: list[Named]) -> None:
    """ConfigError (one line) when an output would name a file of the recording, or another output."""
    check_outputs(recording_inputs(recording), outputs)


def to_csv(recording: str | Path | Telemetry, out: str | Path, what: str = "--csv") -> int:
    """One column per channel, a header line `name [unit]`; returns the number of rows."""
    tel = recording if isinstance(recording, Telemetry) else load(recording)
    units = tel.units()
    names = list(tel)
    cols = np.column_stack([tel[n].astype(np.float64) for n in names]) if names else np.zeros((0, 0))
    fmt = ["%d" if tel[n].dtype.kind in "iu" else "%.9g" for n in names]
    header = ",".join(f"{n} [{units.get(n, '')}]" if units.get(n) else n for n in names)
    with atomic(out, what) as f:
        text = io.TextIOWrapper(f, encoding="utf-8", newline="")
        np.savetxt(text, cols, delimiter=",", header=header, comments="", fmt=fmt)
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
