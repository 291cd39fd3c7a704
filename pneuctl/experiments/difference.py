"""How far apart two runs are: per channel and per metric.

Two runs of one scenario with one seed differ only where the arithmetic does (another CPU
target, another numba or numpy): these functions say by how much, channel by channel (the
largest and rms difference, the first cycle that differs) and metric by metric (absolute and
relative), so a claim such as "generic x86-64 and the host target agree to 1e-12" is a
measurement, not a belief.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

# channels that measure the machine, not the run: they differ between any two runs
MACHINE_CHANNELS = frozenset({"compute_ns", "wake_latency_ns", "host_ns", "overrun", "rows_dropped"})
MACHINE_METRICS = frozenset({"realtime_factor", "compute_us_median"})


@dataclass(frozen=True)
class ChannelDifference:
    name: str
    max_abs: float  # largest |a - b| over the common cycles (NaN equal to NaN)
    rms: float
    first: int | None  # the first cycle whose values are not bit-identical (None: all are)
    scale: float  # the largest |a|, for a relative reading of max_abs


def channel_differences(a: dict[str, np.ndarray], b: dict[str, np.ndarray],
                        skip: frozenset[str] = MACHINE_CHANNELS) -> list[ChannelDifference]:
    """Every channel both recordings have, over the cycles both have."""
    out = []
    for name in a:
        if name in skip or name not in b:
            continue
        n = min(len(a[name]), len(b[name]))
        x = np.asarray(a[name][:n], dtype=np.float64)
        y = np.asarray(b[name][:n], dtype=np.float64)
        same = (x == y) | (np.isnan(x) & np.isnan(y))
        d = np.where(same, 0.0, np.abs(x - y))
        d = np.where(np.isnan(d), np.inf, d)  # a NaN on one side only is the largest difference
        bad = np.flatnonzero(~same)
        finite = x[np.isfinite(x)]
        out.append(ChannelDifference(name, float(d.max()) if n else 0.0,
                                     float(np.sqrt(np.mean(np.square(np.where(np.isfinite(d), d, 0.0))))) if n else 0.0,
                                     int(bad[0]) if len(bad) else None,
                                     float(np.abs(finite).max()) if len(finite) else 0.0))
    return out


@dataclass(frozen=True)
class MetricDifference:
    name: str
    a: Any
    b: Any
    abs: float  # |a - b| (0 for equal non-numbers, inf for unequal ones)
    rel: float  # abs / max(|a|, |b|) (0 when both are 0)


def flat(tree: Any, prefix: str = "") -> dict[str, Any]:
    """Nested metrics (a list of steps, each a dict) as one level: `steps[2].overshoot_Nm`."""
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for k, v in tree.items():
            out.update(flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(tree, list):
        out = {}
        for i, v in enumerate(tree):
            out.update(flat(v, f"{prefix}[{i}]"))
        return out if tree else {prefix: tree}
    return {prefix: tree}


def metric_differences(a: dict[str, Any], b: dict[str, Any],
                       skip: frozenset[str] = MACHINE_METRICS) -> list[MetricDifference]:
    """Every metric both have (nested ones flattened); numbers by value, anything else (names,
    flags, None) by equality; a metric only one side has is an unequal one."""
    a, b = flat(a), flat(b)
    out = []
    for name in b:
        if name not in a and name not in skip:
            out.append(MetricDifference(name, None, b[name], math.inf, math.inf))
    for name, va in a.items():
        if name in skip:
            continue
        if name not in b:
            out.append(MetricDifference(name, va, None, math.inf, math.inf))
            continue
        vb = b[name]
        number = isinstance(va, (int, float)) and isinstance(vb, (int, float)) and \
            not isinstance(va, bool) and not isinstance(vb, bool)
        if number and va is not None and vb is not None:
            if (math.isnan(va) and math.isnan(vb)) or va == vb:
                d = 0.0
            else:
                d = abs(va - vb) if math.isfinite(va) and math.isfinite(vb) else math.inf
            top = max(abs(va), abs(vb))
            out.append(MetricDifference(name, va, vb, d, d / top if top > 0 and math.isfinite(top) else
                                        (0.0 if d == 0 else math.inf)))
        else:
            d = 0.0 if va == vb else math.inf
            out.append(MetricDifference(name, va, vb, d, d))
    return out
