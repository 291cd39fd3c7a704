"""The composed cycle (pneuctl/control/cycle.py): the outputs the telemetry records follow the
blocks' state, whatever mode a call takes.

The compiled step works on the record; the outputs (`out`) are what the telemetry, the status
and the events read. Replayed on the injected parity run (NaN and inf samples and set points,
holds, a fault and its reset), after every call the measured outputs must equal the
estimator's slots, the tank energy and the PID switch their blocks' slots, and the state its
supervisor's slot (and the supervisor's Python `state`, which names the transitions).
"""

from __future__ import annotations

from pneuctl.config import config_model
from pneuctl.control import estimation as es
from pneuctl.control import supervisor as sv
from pneuctl.control import tank as tk
from pneuctl.control import torque_pid as pd
from pneuctl.control.cycle import ControlCycle
from tests.conftest import bits
from tests.reference import parity


def _follows(c: ControlCycle) -> tuple:
    e, t, p, s, o = c.est.x, c.tank.x, c.pid.x, c.sup.x, c.out
    return (bits((o.q, o.dq, o.tau_m, o.F_t1, o.F_t2, o.tank_energy))
            == bits(tuple(float(v) for v in (e[es.X.Q], e[es.X.DQ], e[es.X.TAU_M], e[es.X.F_T1], e[es.X.F_T2],
                                              t[tk.X.T]))),
            o.pid_enabled == p[pd.X.ENABLED], o.state == s[sv.X.STATE], int(c.sup.state) == int(s[sv.X.STATE]))


def test_outputs_follow_the_state_in_every_mode():
    rec, configs = parity.load()
    cycle = ControlCycle.from_config(config_model().model_validate(configs["contact-loss"]))
    seq = parity.calls(rec, "injected")
    ops = {op for op, *_ in seq}
    assert {"step", "hold_step", "fault_step", "enter_fault", "leave_fault"} <= ops, ops
    for i, call in enumerate(seq):
        parity.replay(cycle, [call], lambda c: [0.0])
        assert _follows(cycle) == (True, True, True, True), (i, call[0])
    assert cycle.sup.transitions, "the run must take transitions for the outputs to be tested across them"
