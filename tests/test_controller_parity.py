"""The compiled control cycle against the cycle as it was before it was compiled, live, on recorded inputs.

tests/data/cycle_inputs.npz holds every call the loop made on the ControlCycle in three shipped
scenarios (contact-loss, fault-reset, torque-step) and an injected run (NaN and +-inf in
samples and set points, transient holds, a fault and its reset), recorded by
tests/reference/record_parity.py, with the config frozen beside it. The inputs are replayed
through today's cycle and through the package as it was before the cycle was compiled (commit
ab08b21), frozen in tests/reference/control_pre13, in the same process: after every call every
telemetry control channel must be bit-identical (a NaN counts as one value, its bits being no
result), and the supervisor's transitions identical to the letter. No output bits are stored:
numba compiles for the host CPU, so bits are compared only between two computations made here.
"""

from __future__ import annotations

import numpy as np
import pytest

from pneuctl.config import config_model
from pneuctl.control.cycle import ControlCycle, safe_command_of
from pneuctl.runtime.channels import CONTROL_CHANNELS
from tests.reference import parity
from tests.reference.control_pre13.cycle import ControlCycle as ReferenceCycle

REC, CONFIGS = parity.load()
# what each replay must pass through, or it proves less than it claims
VISITS = {"contact-loss": {"CONTACT", "HOLD", "REALIGN"}, "fault-reset": {"FAULT", "REALIGN"},
          "torque-step": {"CONTACT"}, "injected": {"CONTACT", "FAULT"}}


def _run(cls, name: str) -> tuple[np.ndarray, list]:
    cfg = config_model().model_validate(CONFIGS["contact-loss" if name == "injected" else name])
    cycle = cls(cfg.controller_model, cfg.controller, cfg.supervisor, cfg.loop.period, safe_command_of(cfg.plant))
    out = parity.replay(cycle, parity.calls(REC, name), parity.outputs)
    return out, [list(t) for t in cycle.sup.transitions]


@pytest.mark.parametrize("name", parity.SCENARIOS)
def test_cycle_matches_the_pre_change_cycle(name):
    got, got_tr = _run(ControlCycle, name)
    want, want_tr = _run(ReferenceCycle, name)
    assert got.shape == want.shape
    differ = ~((got == want) | (np.isnan(got) & np.isnan(want)))
    if differ.any():
        calls, chans = np.nonzero(differ)
        first = calls.min()
        names = [CONTROL_CHANNELS[j].name for j in np.flatnonzero(differ[first])]
        pytest.fail(f"{name}: {differ.sum()} values differ in {len(set(calls.tolist()))} calls; first at call "
                    f"{first}: {', '.join(names)} ({got[first][differ[first]].tolist()} vs "
                    f"{want[first][differ[first]].tolist()})")
    assert got_tr == want_tr
    visited = {t[2] for t in want_tr}
    assert VISITS[name] <= visited, f"{name}: the replay never reached {sorted(VISITS[name] - visited)}"

