"""Stuck sensors the watchdog used to miss, reproduced through the same loop and session as
`pneuctl sim` (lockstep SIL, so cycle numbers are exact).

Before the plausibility checks each of these ran to the end without a fault: the frozen
encoder left the measured angle 17 degrees from the true one, the frozen pressure passed
unnoticed, and the 5 mm encoder spike drove u1 to 10 V for a cycle. Now each latches a
fault named after the detector that saw it, and the valves get the safe command from the
cycle of the fault on. (The detectors' own tests: test_plausibility.py.)
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from pneuctl.control.supervisor import State
from pneuctl.experiments.scenario import load_scenario
from pneuctl.experiments.sim import run_scenario
from pneuctl.recording.telemetry import load

REPO = Path(__file__).resolve().parent.parent
Ts = 4.0e-4
SAFE = (5.0, 5.0)  # the default plant.valve.safe_voltage


def move_with(tmp_path: Path, name: str, faults: list, duration: float = 1.2):
    """The reproduction's scenario: move to 0.3 rad over 1 s, with `faults`; hold in FAULT (so the
    whole run is recorded) instead of stopping."""
    sc = {"name": name, "config": str(REPO / "config" / "sil.yaml"), "duration": duration, "seed": 1,
          "overrides": {"watchdog": {"on_fault": "hold"}},
          "trajectory": {"start": 0.0, "segments": [{"move_to": 0.3, "duration": 1.0}]},
          "faults": faults}
    f = tmp_path / f"{name}.yaml"
    f.write_text(json.dumps(sc))
    run = run_scenario(load_scenario(f), tmp_path / name)
    return run, load(tmp_path / name).cycles()


def assert_safe_from(tel, i0: int) -> None:
    """FAULT and the safe command from row i0 to the end; no fault before it."""
    assert np.all(tel["fault"][:i0] == 0) and np.all(tel["state"][:i0] != State.FAULT)
    assert np.all(tel["fault"][i0:] == 1) and np.all(tel["state"][i0:] == State.FAULT)
    assert np.all(tel["u1"][i0:] == SAFE[0]) and np.all(tel["u2"][i0:] == SAFE[1])


def test_frozen_encoder_while_moving_latches_within_two_cycles(tmp_path):
    """x1 frozen from 0.3 s to the end while the link moves (about 3 um of piston travel per
    cycle): x1 + x2 leaves the 3 um tolerance in the second cycle of the freeze. Before, the
    run ended with the measured angle at 0.33 rad and the true one at 0.63 rad, no fault."""
    run, tel = move_with(tmp_path, "freeze-x1", [{"at": 0.3, "kind": "freeze", "channel": "x1"}])
    k0 = int(round(0.3 / Ts))
    assert len(run.result.faults) == 1
    t, cause = run.result.faults[0]
    k = int(round(t / Ts))
    assert k0 < k <= k0 + 2, (k - k0, cause)
    assert cause.startswith("encoder_consistency: x1 + x2 = ") and "beyond +-3.0 um" in cause
    assert_safe_from(tel, k)
    # the controller never acted on a wrong angle: at the fault the estimate is still the truth
    # within the piston travel of the two cycles (3 um each, 0.17 mrad per um of x1)
    assert abs(tel["q"][k - 1] - tel["q_true"][k - 1]) < 0.5e-3


def test_frozen_pressure_latches(tmp_path):
    """p11 frozen for 0.3 s from 0.3 s: with 1 kPa of noise on a 15 Pa ADC step, six
    bit-identical readings in a row do not happen to a live sensor (< 1e-3 per hour)."""
    run, tel = move_with(tmp_path, "freeze-p11",
                         [{"at": 0.3, "kind": "freeze", "channel": "p11", "duration": 0.3}], duration=0.7)
    k0 = int(round(0.3 / Ts))
    assert len(run.result.faults) == 1
    t, cause = run.result.faults[0]
    k = int(round(t / Ts))
    assert k == k0 + 5, cause  # readings k0 .. k0 + 5 are the six identical ones
    assert cause.startswith("pressure_stuck: p11 read ") and "6 times in a row (limit 6" in cause
    assert_safe_from(tel, k)
    assert np.all(tel["p11"][k0:k + 1] == tel["p11"][k0])


@pytest.mark.parametrize("channel", ["x1", "x2"])
def test_encoder_spike_latches_before_the_step_acts_on_it(tmp_path, channel):
    """One sample with 5 mm added to an encoder. Before, no fault, and the controller drove u1
    to 10 V for that cycle; the sample is judged before the control step, so the valves get
    the safe command in the very cycle of the spike."""
    run, tel = move_with(tmp_path, f"spike-{channel}",
                         [{"at": 0.3, "kind": "spike", "channel": channel, "value": 5e-3, "duration": 0}],
                         duration=0.5)
    k0 = int(round(0.3 / Ts))
    assert len(run.result.faults) == 1
    t, cause = run.result.faults[0]
    assert int(round(t / Ts)) == k0
    assert re.match(rf"encoder_rate: {channel} moved (499|500)\d\.\d um in one cycle after -?\d\.\d um \(growth limit "
                    r"31\.5 um at 1\.024e\+04 rad/s2\)$", cause), cause
    assert_safe_from(tel, k0)
    # the controller's outputs before the spike were its own, not the safe command
    assert np.any(tel["u1"][k0 - 50:k0] != SAFE[0])
