"""The control cycle is the cycle as it was before issue 13 compiled it, on recorded inputs.

tests/data/parity_pre13.npz holds every call the loop made on the ControlCycle in three
shipped scenarios (contact-loss, fault-reset, torque-step) and an injected run (NaN and
+-inf in samples and set points, transient holds, a fault and its reset), made with the code
at ab08b21 by tests/reference/record_parity.py, with the config frozen beside it. Replayed
through today's cycle, every telemetry control channel after every call must be
bit-identical (compared as per-block SHA-256 digests; a NaN counts as one value, its bits
being no result), and the supervisor's transitions identical to the letter.

The frozen pre-change package (tests/reference/control_pre13) is replayed too: it must
reproduce its own recording, which shows that the replay reproduces what the loop did.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pneuctl.config import config_model
from pneuctl.control.cycle import ControlCycle, safe_command_of
from pneuctl.runtime.channels import CONTROL_CHANNELS
from tests.reference import parity
from tests.reference.control_pre13.cycle import ControlCycle as ReferenceCycle
from tests.reference.record_parity import digests, outputs

REC, CONFIGS = parity.load()


def _cycle(cls, name: str):
    cfg = config_model().model_validate(CONFIGS["contact-loss" if name == "injected" else name])
    return cls(cfg.controller_model, cfg.controller, cfg.supervisor, cfg.loop.period, safe_command_of(cfg.plant))


def _check(cls, name: str) -> None:
    assert json.loads(str(REC["channels"])) == [ch.name for ch in CONTROL_CHANNELS]
    cycle = _cycle(cls, name)
    out = parity.replay(cycle, parity.calls(REC, name), outputs)
    got, want = digests(out), REC[f"{name}/out"]
    assert got.shape == want.shape
    bad = np.argwhere(got != want)
    if len(bad):
        block = int(REC["block"])
        first = bad[np.argmin(bad[:, 0])]
        names = sorted({CONTROL_CHANNELS[j].name for b, j in bad if b == first[0]})
        pytest.fail(f"{name}: {len(bad)} (block, channel) digests differ; first in calls "
                    f"[{first[0] * block}, {(first[0] + 1) * block}): {', '.join(names)}")
    assert [list(t) for t in cycle.sup.transitions] == json.loads(str(REC[f"{name}/transitions"]))


@pytest.mark.parametrize("name", parity.SCENARIOS)
def test_cycle_matches_the_pre_change_cycle(name):
    _check(ControlCycle, name)


@pytest.mark.parametrize("name", parity.SCENARIOS)
def test_frozen_reference_reproduces_its_recording(name):
    _check(ReferenceCycle, name)
