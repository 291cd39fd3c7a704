"""The loop's one compiled step (pneuctl/runtime/step.py): the watchdog's judgement, then the
cycle in the mode it leaves, for every kind of cycle.

Each test drives the step as the loop does and compares it with the watchdog judging alone
(`check_sample`, the same compiled judgement) and with the blocks' states before the call.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hal.contract import SensorSample, ValveCommand
from pneuctl.config import load_config
from pneuctl.control import force_control as fc
from pneuctl.control.cycle import ControlCycle
from pneuctl.control.supervisor import State
from pneuctl.runtime import step
from pneuctl.runtime.watchdog import CAUSE, NEW, TRANSIENT, WROTE, Watchdog

REPO = Path(__file__).resolve().parent.parent
GOOD = dict(p11=4e5, p12=4e5, p21=4e5, p22=4e5, x1=0.0, x2=0.0)


@pytest.fixture(scope="module")
def cfg():
    return load_config(REPO / "config" / "sil.yaml")


def _call(one, wd, cycle, s: SensorSample, k: int, events: int = 0):
    sp = cycle.setpoints
    return one(wd.mem, cycle.mem, events, s.status, s.index, s.valid, s.p11, s.p12, s.p21, s.p22, s.x1, s.x2, 0,
               k * 400_000, k * cycle.Ts, sp.q_d2, sp.tau_d_f, sp.stiffness, sp.damping, cycle.sup.unified)


def test_a_refused_sample_latches_what_the_watchdog_alone_finds_and_the_chain_does_not_run(cfg):
    wd, cycle = Watchdog.from_config(cfg), ControlCycle.from_config(cfg)
    alone = Watchdog.from_config(cfg)
    one = step.compiled(wd, cycle)
    good = SensorSample(index=1, **GOOD)
    w, trans, u1, u2 = _call(one, wd, cycle, good, 0)
    assert w == 0 and trans == 0 and math.isfinite(u1) and math.isfinite(u2)
    assert alone.check_sample(good, 0, now_ns=0) is None
    alone.commanded(ValveCommand(u1, u2))
    bad = SensorSample(index=2, **{**GOOD, "x1": 0.5})  # outside the stroke
    m = cycle.mem[0]
    chain = ("obs_x", "tank_x", "alloc_x", "fc1_x", "fc2_x")  # every block the chain runs past the estimator
    before = {f: m[f].tobytes() for f in chain}
    w, trans, u1, u2 = _call(one, wd, cycle, bad, 1, WROTE)
    cause = alone.check_sample(bad, 0, now_ns=400_000)
    assert cause is not None and "outside the stroke" in cause
    assert w & NEW and wd.judged(w) == cause and wd.fault == cause
    assert (u1, u2) == (cycle.safe.u1, cycle.safe.u2)
    assert {f: m[f].tobytes() for f in chain} == before  # the chain did not run on it
    assert m["sup_x"][0] == float(State.FAULT) and cycle.out.pid_enabled == 0.0
    cycle.transitions(1 * cycle.Ts, trans, wd.fault)
    assert cycle.sup.transitions[-1][1:4] == ("TRACKING", "FAULT", cause)


def test_a_non_finite_command_latches_and_the_safe_command_goes_out_in_its_cycle(cfg):
    wd, cycle = Watchdog.from_config(cfg), ControlCycle.from_config(cfg)
    one = step.compiled(wd, cycle)
    k2 = cycle.mem[0]["fc2_k"]
    k2[fc.K.LAM] = math.nan  # the force controller of cylinder 2 computes NaN
    w, trans, u1, u2 = _call(one, wd, cycle, SensorSample(index=1, **GOOD), 0)
    text = wd.judged(w)
    assert w & NEW and text is not None and text.startswith("non-finite valve command u1=")
    assert "u2=nan" in text and wd.fault == text
    assert (u1, u2) == (cycle.safe.u1, cycle.safe.u2) and cycle.out.u2 == cycle.safe.u2
    cycle.transitions(0.0, trans, wd.fault)
    assert [t[1:3] for t in cycle.sup.transitions] == [("TRACKING", "FAULT")]
    assert cycle.out.tau_trq == 0.0 and cycle.out.F_d1 == 0.0 and cycle.out.rho == 1.0


def test_a_transient_read_error_holds_the_last_command_and_counts(cfg):
    wd, cycle = Watchdog.from_config(cfg), ControlCycle.from_config(cfg)
    one = step.compiled(wd, cycle)
    s = SensorSample(index=1, **GOOD)
    _, _, u1, u2 = _call(one, wd, cycle, s, 0)
    energy = cycle.out.tank_energy
    for k in range(1, cfg.watchdog.transient_cycles):
        w, trans, h1, h2 = _call(one, wd, cycle, s, k, WROTE | TRANSIENT)
        assert w == 0 and trans == 0 and (h1, h2) == (u1, u2)  # the valves hold the last command
        assert cycle.out.tank_power_in == cycle.out.tank_power_out == 0.0 and cycle.out.tank_energy == energy
    wd.texts["transient"] = "frame late"
    w, trans, h1, h2 = _call(one, wd, cycle, s, cfg.watchdog.transient_cycles, WROTE | TRANSIENT)
    text = wd.judged(w)
    assert w & NEW and w & CAUSE and text == (f"{cfg.watchdog.transient_cycles} consecutive transient driver "
                                              f"errors (limit {cfg.watchdog.transient_cycles}; last: frame late)")
    assert (h1, h2) == (cycle.safe.u1, cycle.safe.u2) and wd.transient_total == cfg.watchdog.transient_cycles
