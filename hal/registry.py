"""Drivers chosen by name from the config (`driver: sil|can|daqmx`)."""

from __future__ import annotations

import importlib
from typing import Any, Callable

from hal.configfile import ConfigError
from hal.contract import Driver

# name -> module that registers it; imported on first use so that a missing optional
# backend (nidaqmx, ...) only matters to the configs that ask for it
KNOWN_DRIVERS = {"sil": "hal.sil.driver"}

_factories: dict[str, Callable[..., Driver]] = {}


def register(name: str):
    """Class decorator: make a Driver subclass available as `driver: name`.

    The class must have a `from_config(config)` classmethod taking the validated root
    config (any object with `.loop.period`, `.plant` and the driver's own section).
    """

    def deco(cls):
        cls.name = name
        _factories[name] = cls.from_config
        return cls

    return deco


def available() -> list[str]:
    return sorted(KNOWN_DRIVERS)


def create(name: str, config: Any, **options: Any) -> Driver:
    """Build the driver named `name` for `config`; ConfigError if there is no such driver.

    `options` go to the driver's from_config (e.g. realtime=True for the sil driver).
    """
    if name not in _factories:
        module = KNOWN_DRIVERS.get(name)
        if module is None:
            raise ConfigError(f"driver: unknown driver {name!r}; available: {', '.join(available())}")
        importlib.import_module(module)
    return _factories[name](config, **options)
