"""Drivers chosen by name from the config (`driver: sil|can|daqmx|...`), the python-can way.

A `DriverSpec` names a driver's class and its config section lazily, as "module:attribute"
strings, so that a missing optional backend (nidaqmx, ...) only matters to the configs that
ask for it. Built-in specs are listed here; a lab adds its own driver, without editing
pneuctl, by exposing a DriverSpec in its package's entry-point group `pneuctl.drivers`:

    # the lab's pyproject.toml
    [project.entry-points."pneuctl.drivers"]
    ethercat = "labdrivers.ethercat:SPEC"     # SPEC = DriverSpec("ethercat", "labdrivers.ethercat:Driver", ...)
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from functools import lru_cache
from importlib import metadata
from typing import Any

from hal.configfile import ConfigError
from hal.contract import ConfigCheck, Driver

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
    simulated: bool = False  # the driver simulates the plant itself (scenarios can run on it)

    def load_driver(self) -> type[Driver]:
        cls = _load(self.driver)
        if not (isinstance(cls, type) and issubclass(cls, Driver)):
            raise ConfigError(f"driver: {self.name}: {self.driver} is not a hal.contract.Driver subclass")
        return cls

    def load_model(self) -> Any:
        return _load(self.config_model) if self.config_model else None


BUILTIN: dict[str, DriverSpec] = {
    "sil": DriverSpec("sil", "hal.sil.driver:SilDriver", section="sil", config_model="hal.sil.config:SilConfig",
                      description="software-in-the-loop: the simulated plant behind the contract", simulated=True),
    "daqmx": DriverSpec("daqmx", "hal.daqmx.driver:DaqmxDriver", section="daqmx",
                        config_model="hal.daqmx.config:DaqmxConfig",
                        description="NI-DAQmx hardware through nidaqmx (pneuctl[daqmx]): hardware-timed single "
                                    "point on one sample clock, encoder counters, the device's watchdog"),
    # the daqmx driver on a simulated NI device (hal.daqmx.simulated): nidaqmx's own code runs,
    # only its interpreter layer (the C library calls) is simulated, backed by the SIL plant. Its
    # section is `sil:` (the plant), so scenarios and the SIL plant's checks apply; it reads the
    # rig's channels from the `daqmx:` section beside it.
    "daqmx-sim": DriverSpec("daqmx-sim", "hal.daqmx.simulated:SimulatedDaqmxDriver", section="sil",
                            config_model="hal.sil.config:SilConfig",
                            description="the daqmx driver on a simulated NI device backed by the SIL plant",
                            simulated=True),
    "can": DriverSpec("can", "hal.can.driver:CanDriver", section="can", config_model="hal.can.config:CanConfig",
                      description="CAN / CAN FD over python-can (SocketCAN on the rig), frames from a DBC file"),
    # the can driver with its device emulator in-process: a driver of its own because scenarios
    # need `simulated` (a property of the spec) and the plant; its section is the emulator's
    # plant (sil:, with every SIL check), the frames come from the config's can: section
    "can-emulated": DriverSpec("can-emulated", "hal.can.emulated:CanEmulatedDriver", section="sil",
                               config_model="hal.sil.config:SilConfig",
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


def check_config(name: str, section: Any, period: float) -> ConfigCheck:
    """The driver's own checks of its section (errors and summary lines), without hardware."""
    return spec(name).load_driver().check_config(section, period)
