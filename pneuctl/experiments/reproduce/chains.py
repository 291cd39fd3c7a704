"""The experiments of `pneuctl reproduce` and the two chains each one runs with.

The experiments are the shipped scenarios of config/scenarios/ (contact loss, the 2/5/7/8 Hz
sines, the torque steps). Each runs twice:

- **paper**: the chain of the paper alone, every addition of this project switched off
  (`PAPER_CHAIN`, merged over the scenario's config);
- **shipped**: the default config as it ships.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from hal.configfile import ConfigTree, deep_merge
from pneuctl.config import validate_config
from pneuctl.experiments.scenario import LoadedScenario, Scenario, load_scenario

SCENARIO_DIR = Path(__file__).resolve().parents[3] / "config" / "scenarios"

# Every addition beyond the paper, off. reference_lead and feedforward are inert here with the
# shipped defaults (the lead acts only with spool_model, feedforward defaults to 0), but they are
# pinned so that the paper chain stays the paper's if a default changes.
PAPER_CHAIN: dict[str, Any] = {"controller": {
    "torque_pid": {"derivative_filter": 0.0, "reference_filter": False, "feedforward": 0.0},
    "force": {"integral_gain": 0.0, "leak_model": False, "spool_model": False, "reference_lead": False}}}
CHAINS: dict[str, dict[str, Any]] = {"paper": PAPER_CHAIN, "shipped": {}}
CHAIN_TITLES = {"paper": "paper chain", "shipped": "shipped chain"}

FREQUENCIES = (2, 5, 7, 8)
SCENARIOS = ("contact-loss",) + tuple(f"torque-sine-{f}hz" for f in FREQUENCIES) + ("torque-step",)

# --quick: the same scenarios cut short, one frequency. Contact at ~1.4 s, the fit from ~2.4 s:
# 3.0 s leave three 5 Hz periods; the loss is at 6.0 s and the paper chain settles by 6.25 s;
# the first step is at 3.0 s.
QUICK: dict[str, float] = {"contact-loss": 6.4, "torque-sine-5hz": 3.0, "torque-step": 3.5}


def load_chain_scenario(path: str | os.PathLike, overrides: dict[str, Any]) -> LoadedScenario:
    """`load_scenario(path)` with `overrides` merged over the config after the scenario's own.

    The merged config is validated again (never patched in place), and the scenario's recorded
    `overrides` include the extra ones, so a run's telemetry header says which chain it ran.
    """
    ls = load_scenario(path)
    if not overrides:
        return ls
    t = ls.config_tree
    tree = ConfigTree(data=deep_merge(t.data, overrides), origins=t.origins, file=t.file, files=t.files)
    cfg = validate_config(tree)
    sc = Scenario.model_validate(ls.scenario.model_dump() | {"overrides": deep_merge(ls.scenario.overrides,
                                                                                      overrides)})
    return LoadedScenario(sc, cfg, ls.file, tree)
