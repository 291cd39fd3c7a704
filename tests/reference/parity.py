"""Replay of the recorded cycle inputs (tests/data/cycle_inputs.npz, see record_parity.py)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hal.contract import SensorSample
from pneuctl.runtime.channels import CONTROL_CHANNELS

DATA = Path(__file__).resolve().parents[1] / "data"
SCENARIOS = ("contact-loss", "fault-reset", "torque-step", "injected")


def _no_nulls(tree):
    # a dumped None is a field left at its default; validators of some such fields refuse None
    if isinstance(tree, dict):
        return {k: _no_nulls(v) for k, v in tree.items() if v is not None}
    return tree


def load() -> tuple[dict, dict]:
    """(recording, frozen config trees by scenario)."""
    with np.load(DATA / "cycle_inputs.npz") as z:
        rec = {k: z[k] for k in z.files}
    return rec, _no_nulls(json.loads((DATA / "cycle_inputs_config.json").read_text()))


def calls(rec: dict, name: str) -> list[tuple]:
    """Per recorded call: (op, k, sample values, set points, unified, cause)."""
    ops = json.loads(str(rec["ops"]))
    base = "contact-loss" if name == "injected" else name
    op = rec[f"{name}/op"].tolist()
    causes = json.loads(str(rec[f"{name}/causes"]))
    unified = rec[f"{name}/unified"].tolist()
    if name != "injected":
        ks, ss, sps = rec[f"{base}/k"].tolist(), rec[f"{base}/s"].tolist(), rec[f"{base}/sp"].tolist()
    else:
        steps = np.flatnonzero(rec[f"{base}/op"] == ops.index("step"))
        ks = rec[f"{base}/k"][steps].tolist()
        ss, sps = rec[f"{base}/s"][steps].tolist(), rec[f"{base}/sp"][steps].tolist()
        for i, what, j, v in json.loads(str(rec["injections"])):
            if what == "sample":
                ss[i][j] = v
            elif what == "sp":
                sps[i][j] = v
    return [(ops[o], ks[i], ss[i], sps[i], unified[i], causes[i]) for i, o in enumerate(op)]


# where the frozen pre-change cycle keeps each control channel's value (its attributes)
FROZEN_SOURCES = {
    "t": "t", "state": "sup.state", "q": "est.q", "dq": "est.dq", "q_d": "q_d", "q_d2": "setpoints.q_d2",
    "tau_m": "est.tau_m", "tau_ext_hat": "tau_ext_hat", "tau_d_f": "setpoints.tau_d_f", "tau_imp": "tau_imp",
    "tau_trq": "tau_trq", "Gamma": "Gamma", "tau_d": "tau_d", "rho": "rho", "tank_energy": "tank.T",
    "tank_power_in": "tank.power_in", "tank_power_out": "tank.power_out", "tank_limited": "tank.limited",
    "d_imp": "setpoints.damping",
    "k_imp": "setpoints.stiffness", "pid_enabled": "pid.enabled", "F_d1": "F_d1", "F_d2": "F_d2",
    "F_t1": "est.F_t1", "F_t2": "est.F_t2", "u1": "cmd.u1", "u2": "cmd.u2"}


def outputs(c) -> list[float]:
    """Every telemetry control channel of cycle `c` after a call, in CONTROL_CHANNELS' order:
    today's cycle from its outputs, the frozen one from its attributes."""
    out = getattr(c, "out", None)
    vals = []
    for ch in CONTROL_CHANNELS:
        if out is not None:
            vals.append(float(getattr(out, ch.name)))
            continue
        v = c
        for a in FROZEN_SOURCES[ch.name].split("."):
            v = getattr(v, a)
        vals.append(float(v))
    return vals


def replay(cycle, seq: list[tuple], outputs: Callable) -> np.ndarray:
    """Run the calls through `cycle`; returns the outputs after each call, (calls, channels)."""
    sp = cycle.setpoints
    s = SensorSample()
    out = []
    for op, k, sv, spv, unified, cause in seq:
        sp.q_d2, sp.tau_d_f, sp.stiffness, sp.damping = spv
        cycle.sup.unified = bool(unified)
        if op in ("step", "fault_step"):
            s.index, s.t_ns = k, k * 400_000
            s.p11, s.p12, s.p21, s.p22, s.x1, s.x2 = sv
            getattr(cycle, op)(s, k)
        elif op == "enter_fault":
            cycle.enter_fault(k, cause)
        else:
            getattr(cycle, op)(k)
        out.append(outputs(cycle))
    return np.array(out, np.float64)
