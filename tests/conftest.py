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

Fixtures that compute a run or a sweep for a module's tests are session-scoped: a shuffled
run (`pytest -p random_order --random-order-bucket=global`) enters a module many times, and
a module-scoped one would be computed again each time (an hour instead of minutes). They hold
results the tests only read. A running loop stays module-scoped (it would load the host for
the whole session).

For the non-finite-input convention of the control blocks (pneuctl/control/finite.py), the
fixture `nonfinite` holds:

    nonfinite.bits(x)           x with every float as its exact bits (float.hex), recursively
    nonfinite.state_of(block)   a block's attributes as bits(), for bit-identical comparisons
    nonfinite.refusal_is_a_skip(make, step, inputs, k, pos, bad, safe)
                                runs `inputs` through two fresh blocks: one skips cycle k, the
                                other gets `bad` in argument `pos` of cycle k; asserts that the
                                bad cycle returned `safe`, every other cycle returned bit-identical
                                outputs, and both blocks end in the same state
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable, Sequence

import numpy as np
import pytest

from hal.configfile import deep_merge
from hal.model.params import ModelParams, PlantConfig
from hal.sil import Plant
from hal.sil.config import SilConfig

REPO_ROOT = Path(__file__).resolve().parent.parent

# `pneuctl run` opens its operator socket under $XDG_RUNTIME_DIR by default
# (pneuctl.operator.endpoint): a private directory per test session, inherited by every
# subprocess, so the test runs of two checkouts on one machine never share a socket (a second
# loop on a held socket refuses to start)
os.environ["XDG_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="pneuctl-test-run-")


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


def bits(x: Any) -> Any:
    """x with floats as float.hex (so 0.0 != -0.0 and NaN == NaN), through tuples, lists, dicts."""
    if isinstance(x, float):
        return x.hex()
    if isinstance(x, np.ndarray):  # a block's state or parameter array (pneuctl.control.layout)
        return tuple(float(v).hex() for v in x.ravel())
    if type(x) in (tuple, list):  # not subclasses: ModelParams is a NamedTuple, compared as it is
        return type(x)(bits(v) for v in x)
    if type(x) is dict:
        return {k: bits(v) for k, v in x.items()}
    return x


def state_of(block: Any) -> dict[str, Any]:
    """Every attribute of a control block, floats as exact bits; a block whose state array has
    named slots (pneuctl.control.layout.views) by those names."""
    d = dict(vars(block))
    names = getattr(type(block), "SLOTS", None)
    if names is not None:
        del d["x"]
        d.update({n: getattr(block, n) for n in names})
    return bits(d)


def refusal_is_a_skip(make: Callable[[], Any], step: Callable[[Any, tuple], Any], inputs: Sequence[tuple],
                      k: int, pos: int, bad: float, safe: Any) -> None:
    """A cycle refused for a non-finite input is exactly a skipped cycle (see the docstring above)."""
    assert 0 <= k < len(inputs) - 1, "cycles must follow the refused one: they are what is compared"
    a, b = make(), make()
    out_a = [bits(step(a, x)) for i, x in enumerate(inputs) if i != k]
    out_b = []
    for i, x in enumerate(inputs):
        if i == k:
            x = x[:pos] + (bad,) + x[pos + 1:]
            out = step(b, x)
            assert bits(out) == bits(safe), (k, pos, bad, out)
        else:
            out_b.append(bits(step(b, x)))
    assert out_a == out_b, (k, pos, bad)
    assert state_of(a) == state_of(b), (k, pos, bad)


@pytest.fixture(scope="session")
def nonfinite() -> SimpleNamespace:
    """The helpers above in one namespace: nonfinite.bits, .state_of, .refusal_is_a_skip."""
    return SimpleNamespace(bits=bits, state_of=state_of, refusal_is_a_skip=refusal_is_a_skip)
