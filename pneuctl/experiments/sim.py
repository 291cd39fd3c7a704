"""Run a scenario in SIL lockstep: the same loop core, the simulated plant, scripted events."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import hal
from pneuctl import __version__, commands
from pneuctl.control.cycle import ControlCycle
from pneuctl.control.supervisor import STATE_NAMES, State
from pneuctl.experiments import metrics
from pneuctl.experiments.scenario import LoadedScenario, TorqueFunction, TrajectoryProfile
from pneuctl.recording.events import EventLog
from pneuctl.recording.telemetry import FILE_NAME, TelemetryWriter, load
from pneuctl.runtime.loop import ControlLoop, LoopResult, channels_for, safe_command
from pneuctl.runtime.watchdog import Watchdog


@dataclass
class SimRun:
    out: Path
    result: LoopResult
    metrics: dict
    events: list[dict]
    realtime_factor: float


def apply_command(cycle: ControlCycle, cmd: commands.Command, torque: TorqueFunction | None,
                  trajectory_hold: list, loop: ControlLoop | None = None) -> None:
    if isinstance(cmd, commands.Reset):
        if loop is not None:
            loop.request_reset()
    elif isinstance(cmd, commands.Stop):
        if loop is not None:
            loop.request_stop("stop command")
    elif isinstance(cmd, commands.SetTorque):
        if torque is not None:
            torque.offset = cmd.value
        else:
            cycle.setpoints.tau_d_f = cmd.value
    elif isinstance(cmd, commands.SetImpedance):
        k = cmd.stiffness if cmd.stiffness is not None else cycle.setpoints.stiffness
        cycle.set_impedance(k, damping_ratio=cmd.damping_ratio, damping=cmd.damping)
    elif isinstance(cmd, commands.SetPosition):
        trajectory_hold[0] = cmd.value


def run_scenario(ls: LoadedScenario, out: str | Path, progress: Callable[[int, int], None] | None = None,
                 duration: float | None = None) -> SimRun:
    """Run `ls` for its duration (or `duration`), writing out/telemetry, metrics.json, events.jsonl."""
    sc, cfg = ls.scenario, ls.config
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    Ts = cfg.loop.period
    T_run = sc.duration if duration is None else duration
    n = int(round(T_run / Ts))
    driver = hal.create_driver(cfg.driver, cfg)
    plant = driver.plant
    cycle = ControlCycle.from_config(cfg)
    traj = TrajectoryProfile(sc.trajectory)
    torque = TorqueFunction(sc.torque)
    tau_max = cycle.alloc.tau_max
    timeline: list[tuple[int, str, object]] = []
    for e in sc.environment:
        timeline.append((int(round(e.at / Ts)), "env", e))
    command_text: dict[int, str] = {}
    for c in sc.commands:
        cmd = commands.parse(c.command, tau_max)
        command_text[id(cmd)] = c.command
        timeline.append((int(round(c.at / Ts)), "cmd", cmd))
    timeline.sort(key=lambda x: x[0])
    events: list[dict] = []
    loop_events: list[dict] = []
    held: list = [None]  # a `set position` holds q_d2 at a value instead of the trajectory
    nxt = [0]
    loop_ref: list = [None]
    sp = cycle.setpoints

    def before_cycle(k: int, t: float) -> None:
        i = nxt[0]
        while i < len(timeline) and timeline[i][0] <= k:
            _, kind, what = timeline[i]
            if kind == "env":
                if what.remove_contact:
                    plant.remove_contact()
                    events.append({"t": t, "event": "contact removed"})
                else:
                    plant.set_contact(what.angle, what.stiffness, what.damping)
                    events.append({"t": t, "event": "contact placed", "angle_rad": what.angle})
            else:
                apply_command(cycle, what, torque, held, loop_ref[0])
                events.append({"t": t, "event": "command", "command": command_text[id(what)]})
            i += 1
        nxt[0] = i
        sp.q_d2 = traj(t) if held[0] is None else held[0]
        sp.tau_d_f = torque(t)

    meta = {"kind": "sim", "scenario": sc.model_dump(mode="json"), "config": cfg.model_dump(mode="json"),
            "pneuctl_version": __version__, "period": Ts, "state_names": STATE_NAMES,
            "start_time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    # 1000 rows = 0.4 s simulated, ~50 ms of wall time at the usual real-time factor of 8
    writer = TelemetryWriter(out / FILE_NAME, channels_for(driver), meta, batch=1000)
    driver.configure(safe_command(cfg.controller.safe_voltage))
    driver.activate()
    loop = ControlLoop(driver, cycle, writer, before_cycle=before_cycle,
                       progress=(lambda k: progress(k, n)) if progress else None,
                       watchdog=Watchdog(cfg.watchdog, cfg.controller_model),
                       on_events=loop_events.extend)
    loop_ref[0] = loop
    try:
        res = loop.run(n)
    finally:
        driver.close()
        writer.close()
    events.extend(e for e in loop_events if e["event"] != "stop")
    events.sort(key=lambda e: e["t"])
    (out / "events.jsonl").unlink(missing_ok=True)
    log = EventLog(out / "events.jsonl", console=None)  # the same structlog JSON lines as pneuctl run
    log.batch(events)
    log.close()
    tel = load(out / FILE_NAME)
    m = compute_metrics(ls, tel, events)
    m["realtime_factor"] = T_run / res.wall_s if res.wall_s > 0 else float("inf")
    m["compute_us_median"] = float(sorted(tel["compute_ns"])[len(tel["compute_ns"]) // 2] / 1e3)
    with open(out / "metrics.json", "w") as f:
        json.dump(m, f, indent=2, default=float)
    return SimRun(out, res, m, events, m["realtime_factor"])


def compute_metrics(ls: LoadedScenario, tel, events: list[dict]) -> dict:
    sc, Ts = ls.scenario, ls.config.loop.period
    m: dict = {"scenario": sc.name, "duration_s": float(tel["t"][-1] + Ts), "cycles": int(len(tel["t"]))}
    m.update(metrics.tank_balance(tel, Ts))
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
