"""Faults never corrupt the control state (one NaN sample once disabled the energy tank).

The loop judges each sample before the control step, every block refuses non-finite input,
and a cleared reset puts every block in a defined state. Checked two ways: the reproduced
case (one x1 = NaN sample while torque control runs, a reset later), and a randomised run
(every fault kind, random times, durations, channels and resets; fixed seed) through the
same loop as `pneuctl sim`: afterwards every recorded control-state channel is finite, the
tank never goes below T_l outside FAULT, and its energy balance still holds."""

from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import pytest

from pneuctl.control.supervisor import State
from pneuctl.experiments.scenario import load_scenario
from pneuctl.experiments.sim import run_scenario
from pneuctl.recording.telemetry import load
from pneuctl.runtime.channels import CONTROL_CHANNELS

REPO = Path(__file__).resolve().parent.parent
Ts = 4.0e-4
KINDS = ["drop", "freeze", "spike", "nan", "stale", "timeout", "driver_error", "transient_error", "stall"]
CHANNELS = ["p11", "p12", "p21", "p22", "x1", "x2"]
SPIKE = {"p11": 9e5, "p12": -3e5, "p21": 4e5, "p22": 8e5, "x1": 0.004, "x2": -0.03}


def scenario(path: Path, faults: list, resets: list[float], duration: float) -> Path:
    """Torque control in contact (so the PID draws on the tank), with faults and resets."""
    sc = {"name": path.stem, "config": str(REPO / "config" / "sil.yaml"), "duration": duration, "seed": 3,
          "overrides": {"watchdog": {"on_fault": "hold", "clear_cycles": 10},
                        "supervisor": {"realign_time": 0.05, "hold_time": 0.05},
                        "sil": {"contact": {"enabled": True}}},
          "trajectory": {"start": 0.0, "segments": [{"move_to": -0.8, "duration": 0.2}]},
          "torque": {"offset": 0.3, "amplitude": 0.1, "frequency": 5.0},
          "faults": faults, "commands": [{"at": t, "command": "reset"} for t in resets]}
    path.write_text(json.dumps(sc))
    return path


def check_control_state(tel, T_l: float) -> None:
    for ch in CONTROL_CHANNELS:
        v = tel[ch.name]
        assert np.all(np.isfinite(v)), f"{ch.name} not finite at rows {np.flatnonzero(~np.isfinite(v))[:5]}"
    running = tel["state"] != State.FAULT
    assert np.all(tel["tank_energy"][running] >= T_l), "the tank went below T_l outside FAULT"
    # passivity still checkable from telemetry: T(t) - T(0) is the integral of the recorded powers
    T0 = tel.meta["config"]["controller"]["tank"]["initial"]
    net = np.cumsum((tel["tank_power_in"] - tel["tank_power_out"]) * Ts)
    np.testing.assert_allclose(tel["tank_energy"] - T0, net, rtol=0, atol=1e-14)


def test_one_nan_sample_no_longer_disables_the_tank(tmp_path):
    """The reproduced defect: x1 = NaN for one sample at 1.0 s, in contact with the PID on;
    a reset at 1.2 s. Before the fix tank_energy was NaN from then on and the tank limited
    nothing while the state was back in TRACKING."""
    f = scenario(tmp_path / "one-nan.yaml", [{"at": 1.0, "kind": "nan", "channel": "x1", "duration": 0}],
                 [1.2], duration=2.0)
    ls = load_scenario(f)
    run = run_scenario(ls, tmp_path / "run")
    tel = load(tmp_path / "run").cycles()
    T_l = ls.config.controller.tank.lower
    k = np.rint(tel["t"] / Ts).astype(int)
    assert [(round(t / Ts), c) for t, c in run.result.faults] == [(2500, "x1 is nan")]
    assert tel["state"][k == 2500] == State.FAULT and tel["pid_enabled"][k == 2499] == 1  # torque control was on
    cmds = [e for e in run.events if e["event"] == "command"]
    assert len(cmds) == 1 and cmds[0]["accepted"]
    assert tel["state"][-1] != State.FAULT  # back under control
    check_control_state(tel, T_l)
    # the tank works again: it goes on limiting (takes and gives energy) after the reset
    after = k > 3000 + 250
    assert np.ptp(tel["tank_energy"][after]) > 0 and np.all(np.isfinite(tel["tank_energy"][after]))


@pytest.mark.parametrize("seed", [11, 12])
def test_randomised_faults_and_resets_leave_every_control_state_finite(tmp_path, seed):
    rng = random.Random(seed)
    duration = 2.4  # 6000 cycles
    faults = []
    for kind in KINDS * 3:  # every kind, three times, in random order and places
        ev = {"at": round(rng.uniform(0.3, duration - 0.1), 4), "kind": kind}
        if kind == "stall":
            ev["duration"] = 0.001  # lockstep: the plant runs on 1 ms while the loop misses ~2 cycles
        else:
            ev["duration"] = rng.choice([0.0, 0.0, round(rng.uniform(0.001, 0.05), 4)])
        if kind in ("drop", "freeze", "spike", "nan"):
            ev["channel"] = rng.choice(CHANNELS)
        if kind == "spike":
            ev["value"] = SPIKE[ev["channel"]]
        faults.append(ev)
    resets = sorted(round(rng.uniform(0.3, duration - 0.01), 4) for _ in range(40))
    f = scenario(tmp_path / f"random-{seed}.yaml", faults, resets, duration)
    ls = load_scenario(f)
    run = run_scenario(ls, tmp_path / "run")
    tel = load(tmp_path / "run").cycles()
    assert len(tel["t"]) + run.result.missed == round(duration / Ts) and run.result.missed > 0
    check_control_state(tel, ls.config.controller.tank.lower)
    # the run exercised what it claims to: many faults, accepted and refused resets, recoveries
    accepted = [e for e in run.events if e["event"] == "command" and e["accepted"]]
    refused = [e for e in run.events if e["event"] == "command" and not e["accepted"]]
    cleared = [e for e in run.events if e["event"] == "fault cleared"]
    assert len(run.result.faults) >= 5 and len(accepted) >= 5 and len(refused) >= 1 and len(cleared) >= 3
    causes = " | ".join(c for _, c in run.result.faults)
    assert "is nan" in causes  # the nan kind was caught by its value
    # outside FAULT the valves always got a finite command within their range
    assert np.all((tel["u1"] >= 0) & (tel["u1"] <= 10) & (tel["u2"] >= 0) & (tel["u2"] <= 10))
