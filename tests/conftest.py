"""Shared fixtures for the physical-model and SIL-plant tests.

Config variants are built by merging overrides into the defaults' dump and validating the
result again (never `model_copy(update=...)`, which would skip the validators), so a test
cannot run on a parameter set that the config schema would reject.

    params                      ModelParams of the default PlantConfig()
    make_plant_config(valve={...})  PlantConfig with per-section overrides (validated)
    make_params(valve={...})    ModelParams of the same
    make_plant(plant={"valve": {"leak_fraction": 0.0}}, seed=2, initial={"q": 0.3})
                                a hal.sil.Plant; `plant` overrides PlantConfig sections, the
                                keyword arguments override SilConfig fields (nested dicts merge)
    repo_root                   the repository root (config files are found from here, not the cwd)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hal.configfile import deep_merge
from hal.model.params import ModelParams, PlantConfig
from hal.sil import Plant
from hal.sil.config import SilConfig

REPO_ROOT = Path(__file__).resolve().parent.parent


def build_plant_config(**sections: dict[str, Any]) -> PlantConfig:
    """PlantConfig() with field overrides per section, e.g. link={"gravity": 0.0}; validated."""
    return PlantConfig.model_validate(deep_merge(PlantConfig().model_dump(), sections))


def build_sil_config(**fields: Any) -> SilConfig:
    """SilConfig() with field overrides (nested sections as dicts), validated."""
    return SilConfig.model_validate(deep_merge(SilConfig().model_dump(), fields))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def params() -> ModelParams:
    return ModelParams.from_config(PlantConfig())


@pytest.fixture(scope="session")
def make_plant_config():
    return build_plant_config


@pytest.fixture(scope="session")
def make_params():
    def make(**sections: dict[str, Any]) -> ModelParams:
        return ModelParams.from_config(build_plant_config(**sections))

    return make


@pytest.fixture(scope="session")
def make_plant():
    def make(plant: dict[str, dict[str, Any]] | None = None, **sil: Any) -> Plant:
        P = ModelParams.from_config(build_plant_config(**(plant or {})))
        return Plant(P, build_sil_config(**sil))

    return make
