#!/usr/bin/env python3
"""Record the control cycle's inputs on shipped scenarios, for the parity test.

Made once with the code of commit ab08b21 (the cycle before it was compiled); the result is
tests/data/cycle_inputs.npz and the config it was made with, frozen beside it as
tests/data/cycle_inputs_config.json (so later config changes cannot move the inputs).

Every call the loop makes on the ControlCycle is recorded with what it was given: the method
(step, hold_step, fault_step, final_step, enter_fault, leave_fault), k, the sample, the set
points and the supervisor's mode as they were when it ran. Only inputs are kept: outputs are
floating-point bits of this machine, its CPU and its library versions (numba compiles for the
host CPU), so the parity test computes them live, with both implementations, on the machine it
runs on (tests/test_controller_parity.py).

Scenarios: contact-loss (tracking, contact, torque control, contact loss, hold, realign),
fault-reset (FAULT, a refused and an accepted reset, realign), torque-step, and "injected":
contact-loss's inputs replayed with NaN / +-inf in samples and set points, transient
holds and a fault with reset at chosen cycles, so every block's refusal path is covered
(only the injections are stored; the replay applies them to contact-loss's inputs).

    .venv/bin/python tests/reference/record_parity.py
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from hal.contract import SensorSample  # noqa: E402
from pneuctl.control.cycle import ControlCycle  # noqa: E402
from pneuctl.experiments.scenario import load_scenario  # noqa: E402
from pneuctl.experiments.sim import run_scenario  # noqa: E402

DATA = ROOT / "tests" / "data"
OPS = ("step", "hold_step", "fault_step", "final_step", "enter_fault", "leave_fault")
SCENARIOS = ("contact-loss", "fault-reset", "torque-step")
NAN, INF = math.nan, math.inf
# (call index, what): injected into contact-loss's inputs; indices spread over tracking,
# contact with the PID on (from ~k 7600), contact loss, hold and realign
INJECTIONS: list[tuple[int, str, int, float]] = [
    (1500, "sample", 0, NAN), (1501, "sample", 5, INF), (3000, "sample", 3, -INF),
    (8200, "sample", 4, NAN), (8201, "sample", 1, NAN), (8202, "sample", 2, INF),
    (8300, "sp", 1, NAN), (8301, "sp", 0, NAN), (8302, "sp", 3, INF), (8303, "sp", 2, NAN),
    (8400, "hold", 0, 0.0), (8401, "hold", 0, 0.0),
    (9000, "sp", 1, 1e308), (9001, "sample", 0, 1e308),
    (12000, "fault", 0, 0.0), (12100, "reset", 0, 0.0),
    (19500, "sample", 5, NAN), (20500, "sp", 0, -INF),
]


class Recorder:
    """Wraps ControlCycle's methods for one run, recording each call."""

    def __init__(self) -> None:
        self.op: list[int] = []
        self.k: list[int] = []
        self.s: list[tuple] = []
        self.sp: list[tuple] = []
        self.unified: list[int] = []
        self.causes: list[str] = []

    def take(self, c, op: str, k: int, s=None, cause: str = "") -> None:
        sp = c.setpoints
        self.op.append(OPS.index(op))
        self.k.append(k)
        self.s.append((s.p11, s.p12, s.p21, s.p22, s.x1, s.x2) if s is not None else (0.0,) * 6)
        self.sp.append((sp.q_d2, sp.tau_d_f, sp.stiffness, sp.damping))
        self.unified.append(int(c.sup.unified))
        self.causes.append(cause)

    def arrays(self) -> dict:
        return {"op": np.array(self.op, np.uint8), "k": np.array(self.k, np.int64),
                "s": np.array(self.s, np.float64), "sp": np.array(self.sp, np.float64),
                "unified": np.array(self.unified, np.uint8), "causes": np.array(json.dumps(self.causes))}


def record_scenario(name: str) -> tuple[dict, object]:
    ls = load_scenario(ROOT / "config" / "scenarios" / f"{name}.yaml")
    rec = Recorder()
    orig = {op: getattr(ControlCycle, op) for op in OPS}
    cycles: list = []

    def wrap(op):
        f = orig[op]

        def call(self, *a):
            if self not in cycles:
                cycles.append(self)
            s = a[0] if op in ("step", "fault_step") else None
            k = a[-1] if op in ("step", "fault_step") else a[0]
            rec.take(self, op, k, s, a[1] if op == "enter_fault" else "")
            r = f(self, *a)
            return r
        return call

    try:
        for op in OPS:
            setattr(ControlCycle, op, wrap(op))
        with tempfile.TemporaryDirectory() as d:
            run_scenario(ls, d)
    finally:
        for op in OPS:
            setattr(ControlCycle, op, orig[op])
    assert len(cycles) == 1
    return rec.arrays(), ls.config


def replay_injected(base: dict, cfg) -> dict:
    """contact-loss's step inputs through a fresh cycle, with INJECTIONS applied."""
    c = ControlCycle.from_config(cfg)
    rec = Recorder()
    inj: dict[int, list] = {}
    for i, what, j, v in INJECTIONS:
        inj.setdefault(i, []).append((what, j, v))
    steps = np.flatnonzero(base["op"] == OPS.index("step"))
    sp = c.setpoints
    for n, i in enumerate(steps):
        s_vals = base["s"][i].tolist()
        sp_vals = base["sp"][i].tolist()
        op = "step"
        for what, j, v in inj.get(n, []):
            if what == "sample":
                s_vals[j] = v
            elif what == "sp":
                sp_vals[j] = v
            else:
                op = {"hold": "hold_step", "fault": "enter_fault", "reset": "leave_fault"}[what]
        k = int(base["k"][i])
        sp.q_d2, sp.tau_d_f, sp.stiffness, sp.damping = sp_vals
        s = SensorSample(index=k, t_ns=k * 400_000, p11=s_vals[0], p12=s_vals[1], p21=s_vals[2], p22=s_vals[3],
                         x1=s_vals[4], x2=s_vals[5])
        if c.faulted and op == "step":
            op = "fault_step"  # as the loop does until a reset
        rec.take(c, op, k, s if op in ("step", "fault_step") else None, "injected" if op == "enter_fault" else "")
        if op in ("step", "fault_step"):
            getattr(c, op)(s, k)
        elif op == "enter_fault":
            c.enter_fault(k, "injected")
        else:
            getattr(c, op)(k)
    return rec.arrays()


def main() -> None:
    arrays: dict[str, np.ndarray] = {}
    cfgs = {}
    for name in SCENARIOS:
        a, cfg = record_scenario(name)
        cfgs[name] = cfg
        arrays.update({f"{name}/{k}": v for k, v in a.items()})
        print(f"{name}: {len(a['op'])} calls, ops {np.bincount(a['op'], minlength=len(OPS)).tolist()}", flush=True)
    base = {k.split("/")[1]: v for k, v in arrays.items() if k.startswith("contact-loss/")}
    a = replay_injected(base, cfgs["contact-loss"])
    arrays.update({f"injected/{k}": v for k, v in a.items()})
    print(f"injected: {len(a['op'])} calls, ops {np.bincount(a['op'], minlength=len(OPS)).tolist()}")
    # the sample and set points of the injected run are contact-loss's but for INJECTIONS: not stored twice
    for k in ("s", "sp", "k"):
        del arrays[f"injected/{k}"]
    arrays["injections"] = np.array(json.dumps(INJECTIONS))
    arrays["ops"] = np.array(json.dumps(OPS))
    DATA.mkdir(exist_ok=True)
    np.savez_compressed(DATA / "cycle_inputs.npz", **arrays)
    frozen = {name: json.loads(cfg.model_dump_json()) for name, cfg in cfgs.items()}
    (DATA / "cycle_inputs_config.json").write_text(json.dumps(frozen, indent=1, sort_keys=True) + "\n")
    print(f"wrote {DATA / 'cycle_inputs.npz'} ({(DATA / 'cycle_inputs.npz').stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
