"""A clean cycle's compute in one compiled call: the watchdog judges the sample, then the control cycle steps.

The loop's compute is `Watchdog.check_sample`, then `ControlCycle.compute`, then
`check_command`. The first two are one compiled call each (`watchdog.sample_step`,
`cycle.cycle_step`), with Python around each: the sample's values converted once per call,
the watchdog's and the cycle's glue. `judge_and_step` calls both compiled functions from
compiled code, so a clean cycle crosses from Python into compiled code once. They are
called, not inlined: each keeps its one compiled form, and this function compiles in
seconds (inlined, the two took 80 s to compile together). Measured with
scripts/bench_compute.py, alternating with the separate calls: warm, on the recorded
contact-loss cycles, 1.26 against 1.37 us; in the real-time SIL loop (cold caches after
every sleep, where each Python call costs several times its warm time) a median of 4.40
against 5.73 us and a p99 of 18.4 against 20.8 us.

Only a cycle with nothing unusual takes it (`JudgedStep.ready`, tested inside `step`: the
read went well, no fault latched, no estop pending, the cycle not in FAULT). Every other cycle takes the
watchdog's and the cycle's own paths, which handle all cases. Both paths end in the same
Python (`Watchdog.judged`, `ControlCycle.took`) and call the same compiled functions, so
they differ in nothing but the number of calls from Python (the loop's telemetry is
bit-identical either way; tests/test_judged_step.py).
"""

from __future__ import annotations

from pathlib import Path

from hal.contract import SensorSample, ValveCommand
from pneuctl.control.cycle import FAULT, ControlCycle, cycle_step
from pneuctl.control.jit import cache_dir, cached, entry_point
from pneuctl.runtime import plausibility as pl
from pneuctl.runtime import watchdog as wdm
from pneuctl.runtime.watchdog import JUDGE, Watchdog, sample_step


def _judge_and_step(wmem, cmem, status, index, valid, p11, p12, p21, p22, x1, x2, lateness_ns, now_ns,
                    u1_held, u2_held, armed, t, q_d2, tau_d_f, k_imp, d_imp, unified):
    """The watchdog's check of the sample (mode JUDGE); when it is clean, the control cycle.
    Returns (the watchdog's code, the cycle's code, u1, u2); the cycle does not run (codes 0,
    voltages 0) when the watchdog found a cause."""
    w = sample_step(wmem, JUDGE, status, index, valid, p11, p12, p21, p22, x1, x2, lateness_ns, now_ns,
                    u1_held, u2_held, armed)
    if w != 0:
        return w, 0, 0.0, 0.0
    code, u1, u2 = cycle_step(cmem, p11, p12, p21, p22, x1, x2, t, q_d2, tau_d_f, k_imp, d_imp, unified)
    return 0, code, u1, u2


# its cache holds the two callees' code as well: named after every file they are built from
judge_and_step = cached(_judge_and_step, cache_dir("judged", Path(__file__).resolve(), Path(wdm.__file__).resolve(),
                                                   Path(pl.__file__).resolve()))


class JudgedStep:
    """`step` = check_sample + compute of one clean cycle, for the loop (see the module)."""

    def __init__(self, watchdog: Watchdog, cycle: ControlCycle):
        self.watchdog = watchdog
        self.cycle = cycle
        self._checks = watchdog.checks
        # compiled (or loaded from the cache) now, never inside a cycle
        self._call = entry_point(judge_and_step, watchdog.checks.mem, cycle.mem, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                 0.0, 0, 0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0.0, 0.0, True)

    @property
    def ready(self) -> bool:
        """This cycle may take `step`: no fault latched, no estop pending, the cycle not in
        FAULT (the caller knows whether the read went well)."""
        return self.watchdog.ready and self.cycle.sup.state is not FAULT  # (ControlCycle.faulted, one call less)

    def step(self, s: SensorSample, k: int, lateness_ns: int, now_ns: int) -> ValveCommand | None | _NotReady:
        """Judge sample s and, when it is clean, step the cycle and judge its command.

        Returns the command; None when the watchdog found a cause in the sample or in the
        command (latched exactly as check_sample and check_command latch it; on a sample's
        cause the cycle did not run); NOT_READY, having done nothing, when the cycle is not
        `ready` (the caller takes the watchdog's and the cycle's own paths). The readiness and
        the command's check are made here, not in calls of their own: in real time each
        Python call costs several times its warm time."""
        wd = self.watchdog
        c = self.cycle
        if not wd.ready or c.sup.state is FAULT:
            return NOT_READY
        ch = self._checks
        sp = c.setpoints
        t = k * c.Ts
        c.t = t
        w, code, u1, u2 = self._call(ch.mem, c.mem, s.status, s.index, s.valid, s.p11, s.p12, s.p21, s.p22, s.x1,
                                     s.x2, lateness_ns, now_ns, ch.u1, ch.u2, ch.armed, t, sp.q_d2, sp.tau_d_f,
                                     sp.stiffness, sp.damping, c.sup.unified)
        if wd.judged(w, s, lateness_ns) is not None:
            return None
        cmd = c.took(k, code, u1, u2)
        if cmd.u1 - cmd.u1 == 0.0 and cmd.u2 - cmd.u2 == 0.0:  # check_command's test: False for NaN, +-inf
            return cmd
        return None if wd.check_command(cmd) is not None else cmd


class _NotReady:
    def __repr__(self) -> str:
        return "NOT_READY"


NOT_READY = _NotReady()
