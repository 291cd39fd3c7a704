"""Run a scenario in SIL lockstep: the session `pneuctl run` uses, with a lockstep clock and scripted events.

The scenario's environment events act on the simulated plant (the driver's `simulation`,
hal/contract.py) from the loop's per-cycle hook; its operator commands go through the loop's
command port, exactly as an operator's will, and take effect at the same cycle boundary.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from hal.configfile import ConfigError
from hal.contract import Simulation
from pneuctl import commands
from pneuctl.control.limits import JointLimits
from pneuctl.control.supervisor import State
from pneuctl.experiments import metrics
from pneuctl.experiments.scenario import LoadedScenario
from pneuctl.recording.outputs import write_text
from pneuctl.recording.telemetry import FILE_NAME, load
from pneuctl.runtime.loop import LoopResult
from pneuctl.runtime.session import Recording, Script, Session


@dataclass
class SimRun:
    out: Path
    result: LoopResult
    metrics: dict
    events: list[dict]
    realtime_factor: float
    deviations: list[str]  # what happened that the scenario does not expect (`pneuctl sim` exits 3)


class ScenarioScript:
    """The loop's per-cycle hook for a scenario: environment events on the simulated plant
    (`Driver.simulation`), timed commands into the command port, in the order of their cycles."""

    def __init__(self, ls: LoadedScenario, Ts: float, limits: JointLimits):
        sc = ls.scenario
        timeline: list[tuple[int, int, str, object]] = []
        for i, e in enumerate(sc.environment):
            timeline.append((int(round(e.at / Ts)), i, "env", e))
        for i, c in enumerate(sc.commands):
            timeline.append((int(round(c.at / Ts)), len(sc.environment) + i, "cmd",
                             (commands.parse(c.command, limits), c.command, i)))
        timeline.sort(key=lambda x: (x[0], x[1]))
        self.timeline = timeline
        self.next = 0
        self.session: Session | None = None
        self.simulation: Simulation | None = None

    def attach(self, session: Session) -> None:
        assert session.driver is not None
        sim = session.driver.simulation
        if sim is None:  # a spec that says simulated of a driver that gives no simulation
            raise ConfigError(f"driver {session.cfg.driver}: its spec says simulated, but the driver gives no "
                              f"simulation (Driver.simulation) for the scenario's environment events")
        self.session = session
        self.simulation = sim

    def __call__(self, k: int, t: float) -> None:
        session = self.session
        assert session is not None and session.loop is not None
        tl = self.timeline
        i = self.next
        if i >= len(tl) or tl[i][0] > k:
            return
        loop = session.loop
        sim = self.simulation
        while i < len(tl) and tl[i][0] <= k:
            _, _, kind, what = tl[i]
            if kind == "env":
                if what.remove_contact:
                    sim.remove_contact()
                    loop.event(t, "contact removed")
                else:
                    sim.set_contact(what.angle, what.stiffness, what.damping)
                    loop.event(t, "contact placed", angle_rad=what.angle)
            else:
                cmd, text, index = what
                loop.submit(cmd, text, source="scenario", audit={"scenario_command": index})
            i += 1
        self.next = i


def run_scenario(ls: LoadedScenario, out: str | Path, progress: Callable[[int, int], None] | None = None,
                 duration: float | None = None, overwrite: bool = False) -> SimRun:
    """Run `ls` for its duration (or `duration`), writing out/telemetry, metrics.json, events.jsonl.

    `out` is locked for the run; a directory that holds a recording already is refused
    (ConfigError) unless `overwrite`."""
    sc, cfg = ls.scenario, ls.config
    out = Path(out)
    Ts = cfg.loop.period
    T_run = sc.duration if duration is None else duration
    n = int(round(T_run / Ts))
    script = ScenarioScript(ls, Ts, JointLimits.from_config(cfg))
    meta = {"scenario": sc.model_dump(mode="json")}
    with Session.open(cfg, realtime=False, record=Recording(out, overwrite=overwrite, meta=meta),
                      script=Script(sc.trajectory, sc.torque, script,
                                    (lambda k: progress(k, n)) if progress else None)) as session:
        res = session.run(n)
        loop = session.loop
        assert loop is not None
        events = [e for e in loop.events if e["event"] != "stop"]
        session.close()  # everything on disk; the directory stays locked until metrics.json is written
        tel = load(out / FILE_NAME).cycles()
        m = compute_metrics(ls, tel, events)
        m["realtime_factor"] = T_run / res.wall_s if res.wall_s > 0 else float("inf")
        m["compute_us_median"] = float(sorted(tel["compute_ns"])[len(tel["compute_ns"]) // 2] / 1e3)
        write_text(out / "metrics.json", json.dumps(m, indent=2, default=float))
    # judged up to where the loop got: a stop command or a fault stop ends it early
    return SimRun(out, res, m, events, m["realtime_factor"], deviations(ls, events, min(n, res.last_k)))


def deviations(ls: LoadedScenario, events: list[dict], n_cycles: int) -> list[str]:
    """One line per fault the scenario does not list in `expect.faults` and per command the
    loop answered otherwise than its `expect` says (a command superseded before the loop took
    it was not accepted); commands after the run's end (a shorter --duration, a stop) are not
    judged."""
    sc, Ts = ls.scenario, ls.config.loop.period
    out = []
    allowed = set(sc.expect.faults)
    for e in events:
        if e["event"] == "fault" and e.get("kind") not in allowed:
            out.append(f"{ls.file}: a fault the scenario does not expect latched at {e['t']:g} s: {e['cause']} "
                       f"(expect.faults: [{e.get('kind')}] declares it)")
    answered = {e["scenario_command"]: e for e in events if e["event"] == "command" and "scenario_command" in e}
    for i, c in enumerate(sc.commands):
        if int(round(c.at / Ts)) >= n_cycles:
            continue
        e = answered.get(i)
        got = "accepted" if e is not None and e["accepted"] else "refused"
        if got != c.expect:
            why = e["message"] if e is not None else "superseded before the loop took it"
            out.append(f"{ls.file}: commands.{i}: {c.command!r} at {c.at:g} s was {got}, the scenario expects it "
                       f"{c.expect}: {why}")
    return out


def compute_metrics(ls: LoadedScenario, tel, events: list[dict]) -> dict:
    sc, Ts = ls.scenario, ls.config.loop.period
    m: dict = {"scenario": sc.name, "duration_s": float(tel["t"][-1] + Ts), "cycles": int(len(tel["t"]))}
    tk = ls.config.controller.tank
    m.update(metrics.tank_balance(tel, Ts, tk.initial, tk.upper))
    m.update(metrics.tank_limited(tel))
    kind = sc.metrics.kind
    contact_on = [e["t"] for e in events if e.get("to") == State.CONTACT.name]
    m["torque_control_start_s"] = contact_on[0] if contact_on else None
    if kind == "contact_loss":
        removed = [e["t"] for e in events if e["event"] == "contact removed"]
        if removed:
            m.update(metrics.contact_loss(tel, removed[0], Ts, int(State.HOLD)))
        else:
            m["error"] = "the scenario never removes the contact"
    elif kind == "tracking":
        if not contact_on:
            m["error"] = "torque control never started (no contact recognised)"
        elif sc.torque.frequency > 0:
            m.update(metrics.tracking(tel, sc.torque.frequency, contact_on[0] + sc.metrics.settle))
    elif kind == "step":
        m.update(metrics.steps(tel, [s.at for s in sc.torque.steps], float(tel["t"][-1])))
    return m
