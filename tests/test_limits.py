"""Every value that reaches the joint is checked against its limits before anything runs
(pneuctl/control/limits.py): the config's set points and impedance, scenario trajectories,
torque profiles, commands and timed events; the reproduced cases of values that once got
through unchecked each give one line naming the field, the value and the limit; a value at a
limit as shown is accepted. And the safe command must lie in the valve's range at its closed
centre."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from hal.configfile import ConfigError
from pneuctl.cli import main
from pneuctl.config import load_config
from pneuctl.control.limits import JointLimits
from pneuctl.experiments.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
SIL_YAML = REPO / "config" / "sil.yaml"


def config(tmp_path: Path, body: str) -> Path:
    f = tmp_path / "c.yaml"
    f.write_text(f"extends: {SIL_YAML}\n{body}")
    return f


def scenario(tmp_path: Path, **doc) -> Path:
    f = tmp_path / "s.yaml"
    f.write_text(json.dumps({"name": "s", "config": str(SIL_YAML), "duration": 4.0, **doc}))
    return f


def lines_of(call) -> list[str]:
    with pytest.raises(ConfigError) as e:
        call()
    return e.value.lines


@pytest.mark.parametrize("body, expect", [
    ("setpoints: {position: 100, torque: 1e9}\n",
     [r"c\.yaml: setpoints\.position: must be in \[-1\.177, 1\.177\] rad, the soft angle limits \(got 100\)",
      r"c\.yaml: setpoints\.torque: must be in \[-0\.522, 0\.522\] N m, \+-tau_max \(got 1e\+09\)"]),
    ("controller: {impedance: {stiffness: 1.0e+6, damping_ratio: 100}}\n",
     [r"c\.yaml: controller\.impedance\.stiffness: must be in \[0, 2\.75\] N m/rad \(got 1e\+06\): .*15 Hz",
      r"c\.yaml: controller\.impedance\.damping_ratio: must be in \[0, 2\] \(got 100; limits\.max_damping_ratio\)"]),
    ("controller: {impedance: {stiffness: 1.0e+300}}\n",
     [r"c\.yaml: controller\.impedance\.stiffness: must be in \[0, 2\.75\] N m/rad \(got 1e\+300\)"]),
    ("controller: {impedance: {damping: 3.0}}\n",
     [r"c\.yaml: controller\.impedance\.damping: must be in \[0, 0\.387\] N m s/rad \(got 3\): .*d Ts / J_c"]),
    ("plant: {valve: {safe_voltage: [10, 0]}}\n",
     [r"safe_voltage\[0\] must be the closed centre u_center = 5 V within 0\.05 V \(got 10\).*safe_off_centre"]),
    ("plant: {valve: {safe_voltage: [100, -50], safe_off_centre: true}}\n",
     [r"safe_voltage\[0\] must lie in the valve's range \[u_min, u_max\] = \[0, 10\] V \(got 100\)"]),
], ids=["setpoints", "impedance", "stiffness-1e300", "damping", "safe-off-centre", "safe-out-of-range"])
def test_config_values_beyond_the_limits_are_refused(tmp_path, body, expect):
    got = lines_of(lambda: load_config(config(tmp_path, body)))
    assert len(got) == len(expect), got
    for line, pattern in zip(got, expect):
        assert re.search(pattern, line), (line, pattern)


def test_values_at_the_limits_as_shown_are_accepted(tmp_path):
    lim = JointLimits.from_config(load_config(SIL_YAML))
    cfg = load_config(config(tmp_path, f"setpoints: {{position: {lim.q_max:.3f}, torque: 0.522}}\n"
                                       "controller: {impedance: {stiffness: 2.75, damping_ratio: 2}}\n"
                                       "plant: {valve: {safe_voltage: [5.05, 4.95]}}\n"))
    assert cfg.setpoints.torque == 0.522 and lim.torque("t", 0.522) == lim.tau_max


@pytest.mark.parametrize("doc, expect", [
    ({"trajectory": {"segments": [{"move_to": 50, "duration": 1.0}]}},
     [r"trajectory\.segments\.0\.move_to: must be in \[-1\.177, 1\.177\] rad, the soft angle limits \(got 50\)"]),
    ({"trajectory": {"segments": [{"hold": 0.5}, {"move_to": 1.0, "duration": 0.1}]}},
     [r"trajectory\.segments\.1\.move_to: the move from 0 to 1 rad in 0\.1 s peaks at 18\.8 rad/s .* at least "
      r"0\.234 s\)"]),
    ({"trajectory": {"segments": [{"repeat": 3, "segments": [{"move_to": 0.5, "duration": 1},
                                                               {"move_to": 1.5, "duration": 1}]}]}},
     [r"trajectory\.segments\.0\.segments\.1\.move_to: must be in .*\(got 1\.5\)"]),
    ({"torque": {"offset": 100}}, [r"torque\.offset: \|100\| \+ amplitude 0 = 100 N m is above tau_max = 0\.522"]),
    ({"torque": {"offset": 0.4, "amplitude": 0.2}},
     [r"torque\.offset: \|0\.4\| \+ amplitude 0\.2 = 0\.6 N m is above tau_max"]),
    ({"torque": {"steps": [{"at": 1.0, "value": -0.6}]}}, [r"torque\.steps\.0\.value: \|-0\.6\|"]),
    ({"commands": [{"at": 1.0, "command": "set position 3.0"}]},
     [r"commands\.0\.command: position: must be in \[-1\.177, 1\.177\] rad.*\(got 3\)"]),
    ({"commands": [{"at": 1.0, "command": "set impedance --stiffness 1e6 --damping-ratio 100"}]},
     [r"commands\.0\.command: stiffness: must be in \[0, 2\.75\]"]),
    ({"faults": [{"at": 4.5, "kind": "timeout"}], "torque": {"steps": [{"at": 4.0, "value": 0.1}]}},
     [r"faults\.0\.at: at 4\.5 s it would never happen: the run ends at 4 s",
      r"torque\.steps\.0\.at: at 4 s it would never happen"]),
], ids=["move-to-50", "too-fast", "repeat-beyond", "offset-100", "offset-plus-sine", "step", "set-position-3",
        "set-impedance-1e6", "after-the-end"])
def test_scenario_values_beyond_the_limits_are_refused(tmp_path, doc, expect):
    got = lines_of(lambda: load_scenario(scenario(tmp_path, **doc)))
    assert len(got) == len(expect), got
    for line, pattern in zip(got, expect):
        assert line.startswith(str(tmp_path / "s.yaml")) or line.startswith("s.yaml") or "s.yaml" in line
        assert re.search(pattern, line), (line, pattern)


def test_set_torque_at_tau_max_is_accepted_in_a_scenario(tmp_path):
    ls = load_scenario(scenario(tmp_path, commands=[{"at": 1.0, "command": "set torque 0.522"}]))
    assert ls.scenario.commands[0].command == "set torque 0.522"


def test_check_config_shows_the_limits():
    r = CliRunner().invoke(main, ["check-config", str(SIL_YAML)])
    assert r.exit_code == 0
    assert "  limits      angle [-1.177, 1.177] rad (67.4 deg), speed <= 8 rad/s, |tau_d_f| <= 0.522 N m" in r.stdout
    assert "stiffness <= 2.75 N m/rad (15 Hz on J_c), damping <= 0.387 N m s/rad, damping ratio <= 2" in r.stdout


def test_the_measured_angle_leaving_the_soft_limits_latches_a_fault(tmp_path):
    """The soft-limit watchdog cause: a link that starts (or is pushed) past the soft angle
    limit is a fault at once, before any end stop is reached; inside them, none."""
    import math

    from hal.model.params import ModelParams, PlantConfig
    from pneuctl.experiments.sim import run_scenario
    from pneuctl.runtime.watchdog import Watchdog
    from pneuctl.schema.watchdog import WatchdogConfig

    lim = JointLimits.from_config(load_config(SIL_YAML))
    P = ModelParams.from_config(PlantConfig())
    wd = Watchdog(WatchdogConfig(encoder_rate={"enabled": False}, encoder_consistency={"enabled": False}), P,
                  soft_limits=(lim.q_min, lim.q_max))
    from hal.contract import SensorSample

    def at(i, q):
        return SensorSample(index=i, p11=2e5 + 17 * i, p12=2.4e5 + 31 * i, p21=2e5 + 13 * i, p22=2.4e5 + 7 * i,
                            x1=-P.r * q, x2=P.r * q)

    assert wd.check_sample(at(1, lim.q_max - 1e-4), 0) is None
    cause = wd.check_sample(at(2, lim.q_max + 2e-3), 0)
    assert cause == f"soft limit: q = {lim.q_max + 2e-3:.4f} rad outside [-1.177, 1.177] rad (limits.angle_margin " \
                    "inside the end stops)" and wd.fault == cause
    assert lim.q_max < P.q_stop  # the end stops engage beyond it
    # in a run: a link that starts past the soft limit (1.2 rad, inside the stroke)
    f = tmp_path / "start.yaml"
    f.write_text(json.dumps({"name": "past", "config": str(SIL_YAML), "duration": 0.2,
                             "overrides": {"sil": {"initial": {"q": 1.2}}, "setpoints": {"position": 1.17},
                                           "watchdog": {"on_fault": "hold"}},
                             "trajectory": {"start": 1.17}}))
    run = run_scenario(load_scenario(f), tmp_path / "run")
    assert [(round(t / 4e-4), c.split(":")[0]) for t, c in run.result.faults] == [(0, "soft limit")]
    assert math.isclose(run.result.faults[0][0], 0.0, abs_tol=1e-12)
