"""The loop's one compiled step: the watchdog judges the cycle, then the control cycle steps in
the mode that judgement leaves. Every cycle, whatever happened, is this one call.

What the loop brings is an input, not another path: an estop, a read error, a transient
read error (`events`, pneuctl/runtime/watchdog.py), whether the last write reached the
valves (WROTE), the sample, the lateness, the set points. The watchdog's judgement
(`watchdog.judge`: the command the valves held, the estop, the errors and their policy, the
plain checks, the detectors, the lateness, the latch and the reset rule) decides the
cycle's mode (pneuctl/control/cycle.py):

    a fault latched               FAULT_STEP, with ENTER the first time (the PID off)
    no fault, the cycle in FAULT  LEAVE (a reset cleared it), then as below
    no fault, a transient error   HOLD (no sample to act on: the last command)
    no fault                      RUN (the chain)

A non-finite command out of RUN latches COMMAND_NONFINITE and becomes the safe command in
the same call (ENTER, FAULT_KEEP). The command goes into the record for the next cycle's
judgement (what the valves will hold if the write succeeds).

The watchdog's and the cycle's compiled functions are called from here, not inlined: each
keeps its one compiled form, and this compiles in seconds (inlined, the two took 80 s to
compile together). After the call Python only looks at the two codes it returns (0 and 0 in
a cycle where nothing happens): it formats a cause, keeps the fault's text, records
transitions and emits events.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pneuctl.control import cycle as cy
from pneuctl.control import supervisor as sv
from pneuctl.control.jit import cache_dir, cached, entry_point
from pneuctl.runtime import causes
from pneuctl.runtime import plausibility as pl
from pneuctl.runtime import watchdog as wdm
from pneuctl.runtime.causes import Cause
from pneuctl.runtime.watchdog import CAUSE, TRANSIENT, WK, WN

_FAULT = float(sv.State.FAULT)


def loop_cycle(wmem, cmem, events, status, index, valid, p11, p12, p21, p22, x1, x2, lateness_ns, now_ns, t,
               q_d2, tau_d_f, k_imp, d_imp, unified):
    """One cycle (module docstring): returns the watchdog's result (the cause found, NEW,
    CLEARED), the cycle's transitions (4 bits each, in order) and the valve voltages."""
    w = wdm.judge(wmem, events, status, index, valid, p11, p12, p21, p22, x1, x2, lateness_ns, now_ns)
    wm = wmem[0]
    wn = wm["WN"]
    faulted = cmem[0]["sup_x"][sv.X.STATE] == _FAULT
    if wn[WN.LATCHED] != 0:
        mode = cy.FAULT_STEP if faulted else cy.ENTER | cy.FAULT_STEP
    else:
        mode = (cy.LEAVE if faulted else 0) | (cy.HOLD if events & TRANSIENT else cy.RUN)
    trans, u1, u2 = cy.cycle_step(cmem, mode, p11, p12, p21, p22, x1, x2, t, q_d2, tau_d_f, k_imp, d_imp, unified)
    if not (u1 - u1 == 0.0 and u2 - u2 == 0.0):  # False for NaN and +-inf: only RUN can give them
        cv = wm["CV"]
        cv[0] = u1
        cv[1] = u2
        c = Cause.COMMAND_NONFINITE.value
        w = (w & ~CAUSE) | c | wdm.settle(wn, c)
        t2, u1, u2 = cy.cycle_step(cmem, cy.ENTER | cy.FAULT_KEEP, p11, p12, p21, p22, x1, x2, t, q_d2, tau_d_f,
                                   k_imp, d_imp, unified)
        shift = 0
        while trans >> shift:
            shift += 4
        trans |= t2 << shift
    wk = wm["WK"]
    wk[WK.U1_NEXT] = u1
    wk[WK.U2_NEXT] = u2
    return w, trans, u1, u2


# its cache holds the two callees' code as well: named after every file they are built from
loop_step = cached(loop_cycle, cache_dir("loop", Path(__file__).resolve(), Path(wdm.__file__).resolve(),
                                         Path(pl.__file__).resolve(), Path(causes.__file__).resolve()))


def compiled(watchdog: Any, cycle: Any) -> Any:
    """The step for this watchdog's and this cycle's records, compiled (or loaded from the
    cache) now, never inside the first cycle, and called without numba's dispatcher
    (pneuctl/control/jit.py, entry_point). The argument types are those the loop passes."""
    return entry_point(loop_step, watchdog.mem, cycle.mem, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0,
                       0.0, 0.0, 0.0, 0.0, True)
