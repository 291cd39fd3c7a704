"""Recordings into formats people analyse in: CSV, MATLAB .mat (v5), and a header summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pneuctl.recording.telemetry import load


def to_csv(recording: str | Path, out: str | Path) -> int:
    """One column per channel, a header line `name [unit]`; returns the number of rows."""
    tel = load(recording)
    units = tel.units()
    names = list(tel)
    cols = np.column_stack([tel[n].astype(np.float64) for n in names]) if names else np.zeros((0, 0))
    fmt = ["%d" if tel[n].dtype.kind in "iu" else "%.9g" for n in names]
    header = ",".join(f"{n} [{units.get(n, '')}]" if units.get(n) else n for n in names)
    np.savetxt(out, cols, delimiter=",", header=header, comments="", fmt=fmt)
    return len(cols)


def to_mat(recording: str | Path, out: str | Path) -> int:
    """A MATLAB v5 .mat file: one variable per channel (column vectors), plus `units` and
    `state_names` structs and the config as a JSON string; `load('run.mat')` in MATLAB."""
    import json

    from scipy.io import savemat

    tel = load(recording)
    data = {n: tel[n].reshape(-1, 1) for n in tel}
    data["units"] = {n: u for n, u in tel.units().items()}
    data["state_names"] = {f"s{k}": v for k, v in tel.state_names.items()}
    data["config_json"] = json.dumps(tel.meta.get("config", {}))
    savemat(out, data, do_compression=True, oned_as="column")
    return len(tel["t"]) if "t" in tel else 0
