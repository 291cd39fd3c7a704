"""The tank's budget over a long task: the scenarios in config/scenarios/budget/ run
60 s (README, Results, has their numbers); here a part of the soft-contact one, long enough
for the tank to run dry, checks that running dry is visible and stays passive."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pneuctl.experiments.metrics import tank_balance
from pneuctl.experiments.scenario import load_scenario
from pneuctl.experiments.sim import run_scenario
from pneuctl.recording.telemetry import load

BUDGET = Path(__file__).resolve().parent.parent / "config" / "scenarios" / "budget"


@pytest.fixture(scope="session")
def soft(tmp_path_factory):
    d = tmp_path_factory.mktemp("budget")
    ls = load_scenario(BUDGET / "torque-sine-5hz-60s-soft.yaml")
    run = run_scenario(ls, d, duration=4.0)
    return ls, run, load(d).cycles()


def test_budget_scenarios_load():
    for f in sorted(BUDGET.glob("*.yaml")):
        ls = load_scenario(f)
        assert ls.scenario.duration == 60.0 and ls.scenario.torque.frequency == 5.0


def test_running_dry_is_an_event_and_a_metric(soft):
    ls, run, tel = soft
    m = run.metrics
    tk = ls.config.controller.tank
    # the soft, lossy contact drains the tank (~3.5 mW) within a second of torque control
    assert m["tank_limited_first_s"] is not None
    assert m["tank_limited_first_s"] < m["torque_control_start_s"] + 2.0
    assert 0.0 < m["tank_limited_share"] < 1.0
    starts = [e for e in run.events if e["event"] == "tank limiting"]
    ends = [e for e in run.events if e["event"] == "tank limiting ended"]
    assert len(starts) == m["tank_limited_episodes"] and len(ends) >= len(starts) - 1
    assert starts[0]["t"] == pytest.approx(m["tank_limited_first_s"])
    cut = tel["tank_limited"] == 1
    assert np.all(np.isclose(tel["tank_energy"][cut], tk.lower, rtol=1e-9))  # limited only at T_l
    # passive all the same: never below T_l, and the balance recomputed from q_dot and Gamma holds
    assert np.all(tel["tank_energy"] >= tk.lower)
    assert tank_balance(tel, ls.config.loop.period, tk.initial, tk.upper)["tank_balance_error_J"] < 1e-15
