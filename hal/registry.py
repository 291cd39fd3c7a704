"""Drivers chosen by name from the config (`driver: sil|can|daqmx|...`), the python-can way.

A `DriverSpec` names a driver's class and its config section lazily, as "module:attribute"
strings, so that a missing optional backend (nidaqmx, ...) only matters to the configs that
ask for it. Built-in specs are listed here; a lab adds its own driver, without editing
pneuctl, by exposing a DriverSpec in its package's entry-point group `pneuctl.drivers`:

    # the lab's pyproject.toml
    [project.entry-points."pneuctl.drivers"]
    ethercat = "labdrivers.ethercat:SPEC"     # SPEC = DriverSpec("ethercat", "labdrivers.ethercat:Driver", ...)

A driver that simulates the plant says so (`simulated=True`) and gets the one plant-simulation
section, `SIMULATION` (`sil:`: the simulated plant's step, initial state, sensors, contact,
injected faults), with its checks, besides its own section: the section belongs to the
simulation, not to any one driver, so `sil`, `daqmx-sim`, `can-emulated` and a lab's simulated
driver all read the same one and every plant check applies to each.

The root config (pneuctl.config) asks this module, never a driver by name, for everything
about drivers: the sections and their schemas (`sections`, `sections_of`), the checks beyond
the schemas (`check_config`, `check_start`), the sensors (`sensor_noise`) and `doctor`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from functools import lru_cache
from importlib import metadata
from typing import Any, Protocol, cast

from hal.configfile import ConfigError
from hal.contract import ConfigCheck, DoctorCheck, Driver, SensorNoise
from hal.ioranges import io_problems

ENTRY_POINT_GROUP = "pneuctl.drivers"


def _load(ref: str) -> Any:
    module, _, attr = ref.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split(".") if attr else ():
        obj = getattr(obj, part)
    return obj


@dataclass(frozen=True)
class DriverSpec:
    """How to find one driver: its class and its config section, as "module:attribute" refs."""

    name: str  # the value of `driver:` in a config
    driver: str  # "module:Class" of the Driver subclass
    section: str | None = None  # top-level config section the driver reads (None: it has none)
    config_model: str | None = None  # "module:Class" of that section's pydantic model
    description: str = ""
    simulated: bool = False  # the driver simulates the plant itself: it reads SIMULATION's section, and
                             # scenarios run on it (its Driver.simulation takes their environment events)

    def load_driver(self) -> type[Driver]:
        cls = _load(self.driver)
        if not (isinstance(cls, type) and issubclass(cls, Driver)):
            raise ConfigError(f"driver: {self.name}: {self.driver} is not a hal.contract.Driver subclass")
        return cls

    def load_model(self) -> Any:
        return _load(self.config_model) if self.config_model else None


# (candidate fields from the root, message), as hal.configfile.FieldProblems holds them
Problem = tuple[list[tuple[str | int, ...]], str]


class SimulationChecks(Protocol):
    """What the plant-simulation section adds to the checks of a config whose driver is simulated."""

    def check_config(self, section: Any, config: Any) -> ConfigCheck:
        """Checks of the section beyond its schema (paths relative to it) and summary lines;
        `config` is the validated root config (its `loop`, `plant`)."""
        ...

    def check_start(self, section: Any, config: Any) -> list[Problem]:
        """Cross-field problems with the rest of the root config (`plant`, `watchdog`, the
        controller's model), so that every config that validates can start."""
        ...

    def sensor_noise(self, section: Any) -> SensorNoise:
        """The simulated sensors."""
        ...


@dataclass(frozen=True)
class SimulationSpec:
    """The plant-simulation section every simulated driver reads, and its checks, as refs."""

    section: str  # top-level config section
    config_model: str  # "module:Class" of its pydantic model
    checks: str  # "module:attribute" of its SimulationChecks

    def load_model(self) -> Any:
        return _load(self.config_model)

    def load_checks(self) -> SimulationChecks:
        return cast(SimulationChecks, _load(self.checks))


# its name and schema are those of the `sil:` section every shipped config and scenario has
SIMULATION = SimulationSpec("sil", "hal.sil.config:SilConfig", "hal.sil.simulation:PlantSimulation")


BUILTIN: dict[str, DriverSpec] = {
    "sil": DriverSpec("sil", "hal.sil.driver:SilDriver",
                      description="software-in-the-loop: the simulated plant behind the contract", simulated=True),
    "daqmx": DriverSpec("daqmx", "hal.daqmx.driver:DaqmxDriver", section="daqmx",
                        config_model="hal.daqmx.config:DaqmxConfig",
                        description="NI-DAQmx hardware through nidaqmx (pneuctl[daqmx]): hardware-timed single "
                                    "point on one sample clock, encoder counters, the device's watchdog"),
    # the daqmx driver on a simulated NI device (hal.daqmx.simulated): nidaqmx's own code runs,
    # only its interpreter layer (the C library calls) is simulated, backed by the simulated plant
    "daqmx-sim": DriverSpec("daqmx-sim", "hal.daqmx.simulated:SimulatedDaqmxDriver", section="daqmx",
                            config_model="hal.daqmx.config:DaqmxConfig",
                            description="the daqmx driver on a simulated NI device backed by the SIL plant",
                            simulated=True),
    "can": DriverSpec("can", "hal.can.driver:CanDriver", section="can", config_model="hal.can.config:CanConfig",
                      description="CAN / CAN FD over python-can (SocketCAN on the rig), frames from a DBC file"),
    # the can driver with its device emulator in-process: a driver of its own because scenarios
    # need `simulated`, a property of the spec, not of a config value
    "can-emulated": DriverSpec("can-emulated", "hal.can.emulated:CanEmulatedDriver", section="can",
                               config_model="hal.can.config:CanConfig",
                               description="the can driver against its device emulator in this process (python-can "
                               "virtual bus): the SIL plant behind the CAN frames", simulated=True),
}


_broken: dict[str, str] = {}  # entry-point name -> why it could not be loaded


@lru_cache(maxsize=1)
def specs() -> dict[str, DriverSpec]:
    """Built-in specs plus those of installed packages (entry points); a built-in name wins."""
    out: dict[str, DriverSpec] = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
            obj = obj() if callable(obj) and not isinstance(obj, DriverSpec) else obj
        except Exception as e:  # a broken plug-in must not break the configs that do not use it
            _broken[ep.name] = f"entry point {ep.value} of group {ENTRY_POINT_GROUP} failed to load ({e})"
            continue
        if not isinstance(obj, DriverSpec):
            _broken[ep.name] = f"entry point {ep.value} is a {type(obj).__name__}, not a hal.registry.DriverSpec"
            continue
        if obj.section == SIMULATION.section:
            _broken[ep.name] = (f"entry point {ep.value} names {SIMULATION.section}: as its own section, which is "
                                f"the plant simulation's: declare simulated=True to read it")
            continue
        out[obj.name] = obj
    out.update(BUILTIN)
    return out


def available() -> list[str]:
    return sorted(specs())


def spec(name: str) -> DriverSpec:
    s = specs().get(name)
    if s is None:
        if name in _broken:
            raise ConfigError(f"driver: {name}: {_broken[name]}")
        raise ConfigError(f"driver: unknown driver {name!r}; available: {', '.join(available())}")
    return s


def create(name: str, config: Any) -> Driver:
    """Build the driver named `name` for the validated root `config`."""
    return spec(name).load_driver().from_config(config)


def simulation(name: str) -> SimulationSpec | None:
    """The plant simulation the driver `name` reads, when it is simulated."""
    return SIMULATION if spec(name).simulated else None


def sections() -> dict[str, Any]:
    """Every top-level config section a registered driver reads, with its pydantic model: the
    simulation's, and each driver's own (plug-ins included)."""
    out: dict[str, Any] = {SIMULATION.section: SIMULATION.load_model()}
    for s in specs().values():
        if s.section and s.section not in out:
            model = s.load_model()
            if model is not None:
                out[s.section] = model
    return out


def sections_of(name: str) -> list[str]:
    """The sections the driver `name` reads: the simulation's (when simulated), then its own."""
    s = spec(name)
    return ([SIMULATION.section] if s.simulated else []) + ([s.section] if s.section else [])


def _section(config: Any, name: str | None) -> Any:
    return getattr(config, name, None) if name else None


def _under(section: str | None, path: str) -> str:
    return ".".join(p for p in (section, path) if p)


def check_config(name: str, config: Any) -> ConfigCheck:
    """Checks beyond the schemas, without hardware: the simulation's (when the driver is
    simulated), then the driver's own of its section. Error paths are dotted from the root
    ("" for a driver without a section); summary lines in the same order."""
    s = spec(name)
    out = ConfigCheck()
    parts: list[tuple[str | None, ConfigCheck]] = []
    sim = simulation(name)
    if sim is not None:
        parts.append((sim.section, sim.load_checks().check_config(_section(config, sim.section), config)))
    parts.append((s.section, s.load_driver().check_config(_section(config, s.section), config.loop.period)))
    for section, chk in parts:
        out.errors += [(_under(section, path), msg) for path, msg in chk.errors]
        out.summary += chk.summary
    return out


def check_start(name: str, config: Any) -> list[Problem]:
    """Cross-field problems between the driver's sections and the rest of the root config
    (the simulation's: the plant must start and stay stable, the sensors must let the
    watchdog's pressure limits trip), then what the driver's own inputs and outputs can do
    (`Driver.io_ranges`, checked by hal/ioranges.py: the same check for every driver)."""
    sim = simulation(name)
    out = sim.load_checks().check_start(_section(config, sim.section), config) if sim is not None else []
    return out + io_problems(spec(name).load_driver().io_ranges(config), config)


def sensor_noise(name: str, config: Any) -> SensorNoise | None:
    """The sensors the driver `name` reads: its own declaration from its section, else the
    simulation's for a simulated driver; None when neither says."""
    s = spec(name)
    own = s.load_driver().sensor_noise(_section(config, s.section))
    sim = simulation(name)
    if own is None and sim is not None:
        return sim.load_checks().sensor_noise(_section(config, sim.section))
    return own


def doctor(name: str, config: Any) -> list[DoctorCheck] | None:
    """`pneuctl doctor`'s checks the driver `name` declares for the validated root `config`."""
    return spec(name).load_driver().doctor(config)
