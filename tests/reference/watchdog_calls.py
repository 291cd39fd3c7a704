"""Recorded watchdog calls: what the loop asked of its watchdog in a lockstep SIL run, replayed
through any watchdog (the parity test, tests/test_watchdog_parity.py; scripts/bench_watchdog.py).

`record` runs a scenario (a dict as in a scenario file: faults of the SIL injector, commands)
with a watchdog that logs every call the loop and the commands make on it, with copies of the
sample's values (the loop reuses its sample object). `replay` makes the same calls on another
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
from pneuctl.runtime.watchdog import Watchdog

REPO = Path(__file__).resolve().parents[2]
FIELDS = ("index", "t_ns", "host_ns", "lost", "p11", "p12", "p21", "p22", "x1", "x2", "valid", "status")
Call = tuple[Any, ...]


def _sample(s: SensorSample | None) -> tuple | None:
    return None if s is None else tuple(getattr(s, f) for f in FIELDS)


class _Recording(Watchdog):
    log: list[Call]

    @property
    def ready(self) -> bool:
        # never the loop's one compiled call (pneuctl.runtime.judged_step), which judges
        # without check_sample: every sample goes through check_sample, logged (the two paths
        # give the same results: tests/test_judged_step.py)
        return False

    def check_sample(self, s, lateness_ns, driver_error=None, transient=None, now_ns=0):  # type: ignore[no-untyped-def]
        self.log.append(("sample", _sample(s), lateness_ns, driver_error, transient, now_ns))
        return super().check_sample(s, lateness_ns, driver_error, transient, now_ns)

    def check_command(self, cmd):  # type: ignore[no-untyped-def]
        self.log.append(("command", cmd.u1, cmd.u2))
        return super().check_command(cmd)

    def commanded(self, cmd):  # type: ignore[no-untyped-def]
        self.log.append(("commanded", cmd.u1, cmd.u2))
        super().commanded(cmd)

    def trip(self, cause):  # type: ignore[no-untyped-def]
        self.log.append(("trip", cause))
        return super().trip(cause)

    def transient_error(self, what, now_ns):  # type: ignore[no-untyped-def]
        self.log.append(("transient_error", what, now_ns))
        return super().transient_error(what, now_ns)

    def estop(self, who=""):  # type: ignore[no-untyped-def]
        self.log.append(("estop", who))
        super().estop(who)

    def request_reset(self):  # type: ignore[no-untyped-def]
        self.log.append(("reset",))
        return super().request_reset()


def record(sc: dict[str, Any]) -> tuple[Config, list[Call]]:
    """(the run's config, every call its loop made on the watchdog) of scenario dict `sc`."""
    log: list[Call] = []

    class Rec(_Recording):
        pass

    Rec.log = log
    saved = session_module.Watchdog
    session_module.Watchdog = Rec  # type: ignore[misc]
    try:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / f"{sc['name']}.yaml"
            path.write_text(json.dumps(sc))
            ls = load_scenario(path)
            run_scenario(ls, Path(d) / "run")
    finally:
        session_module.Watchdog = saved  # type: ignore[misc]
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
        elif op == "trip":
            r = wd.trip(c[1])
        elif op == "transient_error":
            r = wd.transient_error(c[1], c[2])
        elif op == "estop":
            r = wd.estop(c[1])
        else:
            r = wd.request_reset()
        out.append((r, observe(wd)))
    return out
