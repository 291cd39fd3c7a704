"""The loop's one compiled call for a clean cycle (pneuctl.runtime.judged_step) against the
watchdog's and the cycle's own paths: the same telemetry bit for bit, the same causes.

Each run is made twice through the same loop: as shipped (clean cycles take JudgedStep) and
with JudgedStep switched off (its step answers NOT_READY: every cycle through check_sample
and ControlCycle.compute, as the loop ran before it). Runs with faults of every kind, resets and estops exercise
every switch between the two paths.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import pytest

from hal.contract import SensorSample
from pneuctl.config import load_config
from pneuctl.control.cycle import ControlCycle
from pneuctl.experiments.scenario import load_scenario
from pneuctl.experiments.sim import run_scenario
from pneuctl.recording.telemetry import load
from pneuctl.runtime.judged_step import NOT_READY, JudgedStep
from pneuctl.runtime.watchdog import Watchdog

REPO = Path(__file__).resolve().parent.parent
MACHINE = {"compute_ns", "wake_latency_ns"}  # timing of this machine, not results
KINDS = ["drop", "freeze", "spike", "nan", "stale", "timeout", "driver_error", "transient_error", "stall"]


def _run(path: Path, out: Path, monkeypatch: pytest.MonkeyPatch, judged: bool) -> tuple[dict, list, int]:
    """(telemetry channels, events, cycles that took JudgedStep.step)"""
    taken = [0]
    step = JudgedStep.step

    def counted(self, *a):
        cmd = step(self, *a)
        taken[0] += cmd is not NOT_READY
        return cmd

    with monkeypatch.context() as mp:
        mp.setattr(JudgedStep, "step", counted if judged else lambda self, *a: NOT_READY)
        run = run_scenario(load_scenario(path), out)
    tel = load(out)  # with the exit path's row
    chans = {n: v for n, v in tel.items() if n not in MACHINE}
    events = [{k: v for k, v in e.items() if k != "wall_time"} for e in run.events]
    return chans, events, taken[0]


def _same_runs(path: Path, tmp: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[int, int]:
    a, ea, na = _run(path, tmp / "judged", monkeypatch, True)
    b, eb, nb = _run(path, tmp / "separate", monkeypatch, False)
    assert nb == 0 and na > 0
    assert a.keys() == b.keys()
    for n in a:
        assert a[n].tobytes() == b[n].tobytes(), f"channel {n} differs between the two paths"
    assert ea == eb
    return na, len(load(tmp / "judged").cycles()["t"])


def test_contact_loss_is_bit_identical(tmp_path, monkeypatch):
    taken, rows = _same_runs(REPO / "config" / "scenarios" / "contact-loss.yaml", tmp_path, monkeypatch)
    assert taken == rows  # every cycle: nothing unusual happens


def test_faults_resets_and_estops_are_bit_identical(tmp_path, monkeypatch):
    rng = random.Random(5)
    duration = 2.0
    faults = [{"at": round(rng.uniform(0.2, duration - 0.2), 4), "kind": kind, "duration": 0.02,
               **({"channel": rng.choice(["p11", "p22", "x1"])} if kind in ("freeze", "spike", "nan", "drop")
                  else {})} for kind in KINDS]
    for f in faults:
        if f["kind"] == "spike":
            f["value"] = 9e5 if f["channel"].startswith("p") else 0.004
        if f["kind"] == "stall":
            f["duration"] = 0.001  # lockstep: the plant runs on 1 ms while the loop misses ~2 cycles
    commands = [{"at": t, "command": "reset"} for t in (0.5, 0.9, 1.3, 1.7)]
    commands += [{"at": 1.0, "command": "estop"}, {"at": 1.45, "command": "reset"}]
    sc = {"name": "judged", "config": str(REPO / "config" / "sil.yaml"), "duration": duration, "seed": 3,
          "overrides": {"watchdog": {"on_fault": "hold", "clear_cycles": 10},
                        "supervisor": {"realign_time": 0.05, "hold_time": 0.05},
                        "sil": {"contact": {"enabled": True}}},
          "trajectory": {"start": 0.0, "segments": [{"move_to": -0.8, "duration": 0.2}]},
          "torque": {"offset": 0.3, "amplitude": 0.1, "frequency": 5.0},
          "faults": faults, "commands": commands}
    path = tmp_path / "judged.yaml"
    path.write_text(json.dumps(sc))
    taken, rows = _same_runs(path, tmp_path, monkeypatch)
    tel = load(tmp_path / "judged").cycles()
    f = tel["fault"].astype(int)
    assert np.count_nonzero(np.diff(f) == 1) >= 3 and np.count_nonzero(np.diff(f) == -1) >= 2, \
        "faults latched and cleared by resets several times expected"
    assert 0 < taken < rows


def test_a_refused_sample_latches_the_cause_check_sample_gives_and_the_cycle_does_not_run():
    cfg = load_config(REPO / "config" / "sil.yaml")
    good = SensorSample(index=1, t_ns=0, p11=4e5, p12=4e5, p21=4e5, p22=4e5, x1=0.0, x2=0.0)
    bad = SensorSample(index=2, t_ns=400_000, p11=4e5, p12=4e5, p21=4e5, p22=4e5, x1=0.5, x2=0.0)
    wd_a, cyc_a = Watchdog.from_config(cfg), ControlCycle.from_config(cfg)
    wd_b, cyc_b = Watchdog.from_config(cfg), ControlCycle.from_config(cfg)
    judged = JudgedStep(wd_a, cyc_a)
    assert judged.ready
    cmd = judged.step(good, 0, 0, 0)
    assert cmd is not None
    assert wd_b.check_sample(good, 0, None, None, 0) is None
    ref = cyc_b.compute(good, 0)
    assert (cmd.u1, cmd.u2) == (ref.u1, ref.u2)
    wd_a.commanded(cmd)
    wd_b.commanded(ref)
    X = cyc_a.X.copy()
    assert judged.step(bad, 1, 0, 400_000) is None
    cause = wd_b.check_sample(bad, 0, None, None, 400_000)
    assert cause is not None and "outside the stroke" in cause
    assert wd_a.fault == wd_b.fault == cause and wd_a.new_fault and wd_a.fault_count == 1
    assert cyc_a.X.tobytes() == X.tobytes(), "the cycle must not run on a refused sample"
    assert not judged.ready
