"""A plant-only SIL demo through the driver contract (until the control chain exists)."""

from __future__ import annotations

import math
import time
from typing import Callable

import hal
from hal.contract import CycleInfo, ValveCommand
from pneuctl.config import Config
from pneuctl.control.cycle import safe_command_of


def _program(t: float) -> tuple[float, float, str]:
    """Open-loop valve voltages: pretension, push down into the contact, release."""
    if t < 0.2:
        return 5.3, 5.3, "pretension: both rod sides fill"
    if t < 0.7:
        return 5.0, 5.6, "cylinder 2 pulls: the link moves down onto the contact"
    return 5.0, 5.6, "contact removed: the link swings to the end stop"


def run_demo(cfg: Config, duration: float, echo: Callable[[str], None]) -> None:
    driver = hal.create_driver(cfg.driver, cfg)
    plant = driver.simulation
    assert plant is not None, "the demo needs a simulated driver (the CLI checks the spec)"
    sil = cfg.simulation
    contact = sil.contact.q_c
    Ts = cfg.loop.period
    echo(f"SIL demo: {cfg.name or 'sil'}, plant RK4 at {sil.step * 1e6:g} us, loop {Ts * 1e3:g} ms, "
         f"contact placed at {math.degrees(contact):.2f} deg")
    echo(f"{'t s':>6} {'u1 V':>5} {'u2 V':>5} {'q deg':>8} {'p11':>6} {'p12':>6} {'p21':>6} {'p22':>6} "
         f"{'F_t1 N':>7} {'F_t2 N':>7} {'tau_c Nm':>9}  (pressures in bar abs)")
    plant.set_contact(contact)
    placed = True
    cmd = ValveCommand()
    phase = ""
    driver.configure(safe_command_of(cfg.plant))
    driver.activate()
    n = int(round(duration / Ts))
    info = CycleInfo(period_ns=round(Ts * 1e9))
    t0 = time.perf_counter()
    try:
        for k in range(n):
            info.index = k
            s = driver.read(info)
            t = k * Ts
            if t >= 0.7 and placed:
                plant.remove_contact()
                placed = False
            cmd.u1, cmd.u2, what = _program(t)
            driver.write(cmd, info)
            if what != phase:
                echo(f"-- {t:.3f} s: {what}")
                phase = what
            if k % int(round(0.05 / Ts)) == 0:
                g = driver.truth()
                echo(f"{t:6.3f} {cmd.u1:5.2f} {cmd.u2:5.2f} {math.degrees(g.q):8.3f} {s.p11 / 1e5:6.3f} "
                     f"{s.p12 / 1e5:6.3f} {s.p21 / 1e5:6.3f} {s.p22 / 1e5:6.3f} {g.F_t1:7.2f} {g.F_t2:7.2f} "
                     f"{g.tau_contact:9.4f}")
    finally:
        driver.close()
    wall = time.perf_counter() - t0
    echo(f"done: {n} cycles, {duration:g} s simulated in {wall:.2f} s wall "
         f"(real-time factor {duration / wall:.1f}); valves left at the safe command "
         f"{driver.safe_command.u1:g} V / {driver.safe_command.u2:g} V")
