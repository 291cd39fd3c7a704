"""The plant simulation every simulated driver shares: the checks of its `sil:` section.

`sil`, `daqmx-sim` and `can-emulated` (and any lab driver whose spec says `simulated`) run
the same simulated plant (`hal.sil.Plant`) behind different I/O, and one section configures
it: `hal.registry.SIMULATION`, whose checks are `PlantSimulation` below. A driver gets the
section because it is simulated, never by naming it as its own, so a plant check written
here applies to every simulated driver at once.
"""

from __future__ import annotations

import math
from typing import Any

from hal import registry
from hal.contract import ConfigCheck, IoRanges, SensorNoise
from hal.ioranges import io_problems
from hal.model.params import ModelParams
from hal.sil.config import SilConfig, plant_problems


def section_of(config: Any) -> SilConfig:
    """The simulation section of a validated root config (its defaults when it has none)."""
    return getattr(config, registry.SIMULATION.section, None) or SilConfig()


class PlantSimulation:
    """`hal.registry.SimulationChecks` of the `sil:` section."""

    @staticmethod
    def check_config(section: SilConfig | None, config: Any) -> ConfigCheck:
        """The RK4 step against the loop period; summary lines: the plant's step, seed,
        contact and faults, and how far the plant's fastest mode is from RK4's limit."""
        from hal.model.stability import RK4_LIMIT, modes

        sil = section or SilConfig()
        period = config.loop.period
        out = ConfigCheck()
        n = period / sil.step
        if abs(n - round(n)) > 1e-6 * n:
            out.errors.append(("step", f"must divide loop.period into whole sub-steps (got {sil.step} into "
                                       f"{period}: {n:.3f})"))
        c = sil.contact
        contact = (f"contact at {math.degrees(c.q_c):.2f} deg (k {c.stiffness:g}, d {c.damping:g})"
                   if c.enabled else "no contact at start")
        out.summary.append(f"sil         RK4 step {sil.step * 1e6:g} us ({round(n)} per cycle), seed {sil.seed}, "
                           f"{contact}" + (f", {len(sil.faults)} injected faults" if sil.faults else ""))
        P = ModelParams.from_config(config.plant)
        free = max(modes(P, 0.0, 0.0), key=lambda m: m.lam)
        touch = max(modes(P, c.stiffness, c.damping), key=lambda m: m.lam)
        out.summary.append(f"stability   |lambda h| <= {free.lam * sil.step:.2g} ({free.name.removeprefix('the ')}), "
                           f"{touch.lam * sil.step:.2g} in contact (k_c {c.stiffness:g}, d_c {c.damping:g}); "
                           f"RK4 needs < {RK4_LIMIT}")
        return out

    @staticmethod
    def check_start(section: SilConfig | None, config: Any) -> list[registry.Problem]:
        """The simulated plant must start and stay stable (`plant_problems`, with the watchdog's
        lowest accepted pressure as the floor of the initial pressures), and its sensors must
        read beyond the watchdog's pressure limits, or those limits could never trip. `config`:
        the validated root config (`plant`, `watchdog`, `controller_model`: the watchdog's
        upper limit is the controller's supply plus `watchdog.pressure_margin`)."""
        sil = section or SilConfig()
        wd = config.watchdog
        problems: list[registry.Problem] = list(
            plant_problems(config.plant, sil, (wd.pressure_min, "watchdog.pressure_min")))
        # the sensors against the watchdog's limits: the check every driver's inputs get
        problems += io_problems(PlantSimulation.io_ranges(sil), config)
        return problems

    @staticmethod
    def io_ranges(section: SilConfig | None) -> IoRanges:
        """What the simulated sensors read (`sil.sensors`, the plant's sensor model clips there)."""
        sn = (section or SilConfig()).sensors
        return IoRanges(pressure=(sn.pressure_min, sn.pressure_max),
                        blame={"pressure.high": ["sil.sensors.pressure_max"],
                               "pressure.low": ["sil.sensors.pressure_min"]})

    @staticmethod
    def sensor_noise(section: SilConfig | None) -> SensorNoise:
        return (section or SilConfig()).sensors.noise()
