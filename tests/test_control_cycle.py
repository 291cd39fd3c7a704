"""The composed cycle (pneuctl/control/cycle.py): the plain attributes that the telemetry reads
stay equal to the blocks' state, whatever path a call takes.

The compiled step works on the state array; `step` copies what the telemetry reads into
plain attributes (est.q, tank.T, pid.enabled, sup.state, ...), and the Python paths (fault,
hold, reset, exit) work through the blocks' classes on the same slices. Replayed on the
injected parity run (NaN and inf samples and set points, holds, a fault and its reset), after
every call each copy must equal its slot.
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


def _copies(c: ControlCycle) -> tuple:
    e, t, p, s = c.est.x, c.tank.x, c.pid.x, c.sup.x
    return (bits((c.est.q, c.est.dq, c.est.tau_m, c.est.F_t1, c.est.F_t2, c.tank.T))
            == bits(tuple(float(v) for v in (e[es.Q], e[es.DQ], e[es.TAU_M], e[es.F_T1], e[es.F_T2], t[tk.T]))),
            c.pid.enabled is bool(p[pd.ENABLED]), int(c.sup.state) == int(s[sv.STATE]),
            type(c.tank.limited) is bool and type(c.pid.enabled) is bool)  # the loop compares flags with `is`


def test_telemetry_copies_follow_the_state_on_every_path():
    rec, configs = parity.load()
    cycle = ControlCycle.from_config(config_model().model_validate(configs["contact-loss"]))
    seq = parity.calls(rec, "injected")
    ops = {op for op, *_ in seq}
    assert {"step", "fault_step", "enter_fault", "leave_fault"} <= ops, ops
    for i, call in enumerate(seq):
        parity.replay(cycle, [call], lambda c: [0.0])
        assert _copies(cycle) == (True, True, True, True), (i, call[0])
    assert cycle.sup.transitions, "the run must take transitions for the copies to be tested across them"
