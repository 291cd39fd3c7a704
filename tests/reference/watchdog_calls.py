"""Recorded watchdog calls: what the loop asked of its watchdog in a lockstep SIL run, replayed
through any watchdog (the parity test, tests/test_watchdog_parity.py; scripts/bench_watchdog.py).

`record` runs a scenario (a dict as in a scenario file: faults of the SIL injector, commands)
and logs what the loop asked of its watchdog, as the watchdog's own calls: the commands'
estops and resets at the cycle boundary, and per cycle the inputs of the loop's one step
(the command the last write put on the valves, the sample with its read's error texts, the
command the chain produced). `replay` makes the same calls on another
watchdog and returns, per call, its result and every state the loop or a test reads.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hal.contract import SensorSample, ValveCommand
from pneuctl.config import Config
from pneuctl.experiments.scenario import load_scenario
from pneuctl.experiments.sim import run_scenario
from pneuctl.runtime import session as session_module
from pneuctl.runtime import step as step_module
from pneuctl.runtime import watchdog as wdm
from pneuctl.runtime.watchdog import Watchdog

REPO = Path(__file__).resolve().parents[2]
FIELDS = ("index", "t_ns", "host_ns", "lost", "p11", "p12", "p21", "p22", "x1", "x2", "valid", "status")
Call = tuple[Any, ...]


def _sample(s: SensorSample | None) -> tuple | None:
    return None if s is None else tuple(getattr(s, f) for f in FIELDS)


class _Recording(Watchdog):
    """Logs what the commands ask of the watchdog at the cycle boundary."""

    log: list[Call]

    def estop(self, who=""):  # type: ignore[no-untyped-def]
        self.log.append(("estop", who))
        super().estop(who)

    def request_reset(self):  # type: ignore[no-untyped-def]
        self.log.append(("reset",))
        return super().request_reset()


def _logging_step(log: list[Call]) -> Callable[[Any, Any], Any]:
    """step.compiled, logging every cycle's judgement as the watchdog's own calls: the command
    the last write put on the valves, the sample (with the read's error texts), and the
    command the cycle then produced (when the chain ran)."""
    compiled = step_module.compiled

    def make(wd: Any, cycle: Any) -> Any:
        real = compiled(wd, cycle)
        last: list[float] = []

        def logged(wmem, cmem, events, status, index, valid, p11, p12, p21, p22, x1, x2, lateness_ns, now_ns,
                   *rest):  # type: ignore[no-untyped-def]
            if events & wdm.WROTE and last:
                log.append(("commanded", last[0], last[1]))
            err = wd.texts["driver"] if events & wdm.READ_ERROR else None
            tr = wd.texts["transient"] if events & wdm.TRANSIENT and err is None else None
            sample = (index, 0, 0, 0, p11, p12, p21, p22, x1, x2, valid, status)
            log.append(("sample", sample, lateness_ns, err, tr, now_ns))
            r = real(wmem, cmem, events, status, index, valid, p11, p12, p21, p22, x1, x2, lateness_ns, now_ns,
                     *rest)
            w, trans, u1, u2 = r
            ran = not (w & wdm.CAUSE) and tr is None and wd.wn[wdm.WN.LATCHED] == 0
            if ran:
                log.append(("command", u1, u2))
            last[:] = [u1, u2]
            return r
        return logged
    return make


def record(sc: dict[str, Any]) -> tuple[Config, list[Call]]:
    """(the run's config, every call its loop made on the watchdog) of scenario dict `sc`."""
    log: list[Call] = []

    class Rec(_Recording):
        pass

    Rec.log = log
    saved, saved_step = session_module.Watchdog, step_module.compiled
    session_module.Watchdog = Rec  # type: ignore[misc]
    step_module.compiled = _logging_step(log)  # type: ignore[assignment]
    try:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / f"{sc['name']}.yaml"
            path.write_text(json.dumps(sc))
            ls = load_scenario(path)
            run_scenario(ls, Path(d) / "run")
    finally:
        session_module.Watchdog = saved  # type: ignore[misc]
        step_module.compiled = saved_step  # type: ignore[assignment]
    return ls.config, log


def scenario_file(name: str) -> dict[str, Any]:
    """A shipped scenario as a dict, its config path made absolute."""
    import yaml

    sc = yaml.safe_load((REPO / "config" / "scenarios" / f"{name}.yaml").read_text())
    cfg = Path(sc["config"])
    if not cfg.is_absolute():
        sc["config"] = str((REPO / "config" / "scenarios" / cfg).resolve())
    return sc


def state(wd: Any) -> tuple:
    """Everything the loop, the commands and the detector statistics read of a watchdog."""
    c = wd.checks
    return (wd.fault, wd.current, wd.new_fault, wd.fault_count, wd.reset_pending, wd._clean, wd.transient_total,
            wd.estopped, wd._stale, wd._late, tuple(c.peaks.values()), tuple(c._xs), tuple(c._sum_m), c.armed)


def replay(calls: list[Call], wd: Any, observe: Callable[[Any], tuple] = state) -> list[tuple]:
    """Make `calls` on `wd`: per call (its result, observe(wd))."""
    out = []
    s = SensorSample()
    for c in calls:
        op = c[0]
        if op == "sample":
            if c[1] is None:
                r = wd.check_sample(None, c[2], c[3], c[4], c[5])
            else:
                for f, v in zip(FIELDS, c[1]):
                    setattr(s, f, v)
                r = wd.check_sample(s, c[2], c[3], c[4], c[5])
        elif op == "command":
            r = wd.check_command(ValveCommand(c[1], c[2]))
        elif op == "commanded":
            r = wd.commanded(ValveCommand(c[1], c[2]))
        elif op == "estop":
            r = wd.estop(c[1])
        else:
            r = wd.request_reset()
        out.append((r, observe(wd)))
    return out
