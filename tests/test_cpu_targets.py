"""Determinism across CPUs, measured: a scenario compiled for a generic x86-64 against the host target.

numba compiles for the host CPU, so bits are only reproducible on machines of one kind (same
lock, same CPU features). What another machine may compute is bounded here by running the
contact-loss scenario twice on this one, once for the host and once with
`NUMBA_CPU_NAME=generic` (no AVX2, FMA, AVX-512: a baseline x86-64), and comparing every
metric: times within one cycle, every other number within 1e-6 relative (or 1e-12 absolute
for quantities that are zero up to rounding, such as the tank's balance error), everything
else equal. scripts/cpu_targets.py prints the same comparison for every paper scenario, per
channel too. The first generic run compiles the plant, the cycle and the watchdog once more.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from pneuctl.experiments.difference import metric_differences

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config" / "scenarios" / "contact-loss.yaml"
PERIOD = 4e-4
REL, ABS = 1e-6, 1e-12

pytestmark = pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"),
                                reason="NUMBA_CPU_NAME=generic names the baseline x86-64 target")


def _sim(out: Path, generic: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES")}
    if generic:
        env["NUMBA_CPU_NAME"] = "generic"
    r = subprocess.run([sys.executable, "-m", "pneuctl.cli", "sim", str(SCENARIO), "--out", str(out)], cwd=ROOT,
                       env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads((out / "metrics.json").read_text())


def test_generic_and_host_targets_agree_on_every_metric(tmp_path):
    host = _sim(tmp_path / "host", generic=False)
    generic = _sim(tmp_path / "generic", generic=True)
    diffs = metric_differences(host, generic)
    assert len(diffs) >= 20, [d.name for d in diffs]  # the scenario's metrics, not an empty file
    bad = []
    for d in diffs:
        if d.name.endswith("_s") and isinstance(d.a, float) and isinstance(d.b, float):
            ok = d.abs <= PERIOD * (1 + 1e-9)
        elif isinstance(d.a, (int, float)) and not isinstance(d.a, bool) and math.isfinite(d.abs):
            ok = d.rel <= REL or d.abs <= ABS
        else:
            ok = d.abs == 0
        if not ok:
            bad.append(f"{d.name}: host {d.a!r}, generic {d.b!r}")
    assert not bad, "; ".join(bad)
