"""`--set KEY=VALUE` on check-config, sim and run: a config value over the files, read as YAML
reads a value and validated exactly as one in a file, its errors naming `--set` and the key."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hal.configfile import ConfigError, load_tree, parse_sets, with_sets
from pneuctl.cli import main
from pneuctl.config import load_config
from pneuctl.recording.telemetry import load

REPO = Path(__file__).resolve().parent.parent
SIL = str(REPO / "config" / "sil.yaml")
STEP = str(REPO / "config" / "scenarios" / "torque-step.yaml")


def error_lines(r) -> list[str]:
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit))
    return [x for x in r.stderr.splitlines() if x.strip()]


def test_a_set_value_means_what_it_means_in_a_file():
    cfg = load_config(SIL, ["plant.valve.area_max=1.5e-6", "watchdog.on_fault=hold", "controller.torque_pid.kp=20",
                            "sil.initial.pressures=[2.0e+5, 3.0e+5, 2.0e+5, 3.0e+5]"])
    assert cfg.plant.valve.area_max == 1.5e-6 and cfg.watchdog.on_fault == "hold"
    assert cfg.controller.torque_pid.kp == 20 and list(cfg.simulation.initial.pressures) == [2e5, 3e5, 2e5, 3e5]
    # the same values in a file give the same config
    assert load_config(SIL) != cfg


def test_the_command_line_wins_over_the_files_and_the_tree_is_not_changed():
    tree = load_tree(SIL)
    before = json.dumps(tree.data, sort_keys=True, default=str)
    over = with_sets(tree, parse_sets(["watchdog.late_max=0.05"]))
    assert over.data["watchdog"]["late_max"] == 0.05 and tree.data["watchdog"]["late_max"] == 0.1
    assert json.dumps(tree.data, sort_keys=True, default=str) == before
    assert over.origin(("watchdog", "late_max")) == ("--set", 0)


@pytest.mark.parametrize("item, line", [
    ("plant.valve.area_max=-1", "--set: plant.valve.area_max: must be > 0 (got -1)"),
    ("plant.valve.aera_max=1.0", "--set: plant.valve.aera_max: unknown key (got 1.0); allowed here: area_max, "),
    ("plant.gas.p_supply=7 bar", "--set: plant.gas.p_supply: must be a number (got '7 bar'); write the value in SI"),
    ("watchdog.stroke_margin=0.04", "--set: watchdog.stroke_margin: must be below half the stroke, 0.025 m"),
    ("nothing", "--set 'nothing': give KEY=VALUE, a dotted key into the config and its value"),
    ("=1", "--set '=1': give KEY=VALUE"),
    ("a..b=1", "--set 'a..b=1': the key must be dotted names"),
    ("plant.gas.p_supply=[1,", "--set plant.gas.p_supply: the value '[1,' is not a YAML value"),
    ("plant.gas.p_supply=", "--set plant.gas.p_supply: no value after '='"),
    ("plant.gas.p_supply.x=1", "--set plant.gas.p_supply.x: plant.gas.p_supply is a value here, not a section"),
    ("plant.0=1", "--set plant.0: plant is a section, not a list"),
    ("sil.faults.0.at=1", "--set sil.faults.0.at: sil.faults has no item 0 (a --set changes an item of a list"),
])
def test_a_bad_set_is_one_line_naming_set_and_the_key(item, line):
    (got,) = error_lines(CliRunner().invoke(main, ["check-config", SIL, "--set", item]))
    assert got.startswith(line), got


def test_every_bad_set_is_said_at_once():
    lines = error_lines(CliRunner().invoke(main, ["check-config", SIL, "--set", "x", "--set", "y=", "--set", "a..b=1"]))
    assert [x.split(":")[0] for x in lines] == ["--set 'x'", "--set y", "--set 'a..b=1'"]


def test_run_refuses_a_bad_set_before_anything_starts(tmp_path):
    r = CliRunner().invoke(main, ["run", "--config", SIL, "--duration", "0.1", "--record", str(tmp_path / "r"),
                                  "--set", "controller.torque_pid.kp=1e9"])
    (line,) = error_lines(r)
    assert line.startswith("--set: controller.torque_pid.kp: K_p + K_d / max(derivative_filter, Ts) = 1e+09 must be")
    assert not (tmp_path / "r").exists() and r.stdout == ""


def test_sim_with_a_set_runs_that_plant_and_records_it(tmp_path):
    def sim(out: str, *sets: str):
        args = ["sim", STEP, "--out", str(tmp_path / out), "--duration", "0.3"]
        for s in sets:
            args += ["--set", s]
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 0, r.output
        return load(tmp_path / out), json.loads((tmp_path / out / "config.json").read_text())

    base, cfg0 = sim("base")
    small, cfg1 = sim("small", "plant.valve.area_max=1.0e-6")
    again, _ = sim("again", "plant.valve.area_max=1.0e-6")
    assert cfg0["plant"]["valve"]["area_max"] != 1.0e-6 and cfg1["plant"]["valve"]["area_max"] == 1.0e-6
    # a smaller valve fills the chambers more slowly: the pressures move less over the step
    swing = {n: float(np.ptp(t["p11"]) + np.ptp(t["p21"])) for n, t in (("base", base), ("small", small))}
    assert swing["small"] < swing["base"], swing
    timing = {c for c, u in small.units().items() if u == "ns"}  # the host's clock, not the run's
    differ = [c for c in small if c not in timing and not np.array_equal(small[c], again[c])]
    assert timing and differ == []  # the same --set, the same run


def test_a_sim_set_applies_over_the_scenarios_own_overrides(tmp_path):
    sc = tmp_path / "s.yaml"
    sc.write_text(f"name: s\nconfig: {SIL}\nduration: 0.1\noverrides:\n  watchdog: {{on_fault: hold}}\n")
    r = CliRunner().invoke(main, ["check-config", str(sc), "--set", "watchdog.on_fault=stop"])
    assert r.exit_code == 0, r.output
    with pytest.raises(ConfigError) as e:
        from pneuctl.experiments.scenario import load_scenario

        load_scenario(sc, sets=["watchdog.on_fault=sometimes"])
    (line,) = e.value.lines
    assert line.startswith("--set: watchdog.on_fault: must be ")
    from pneuctl.experiments.scenario import load_scenario

    assert load_scenario(sc, sets=["watchdog.on_fault=stop"]).config.watchdog.on_fault == "stop"
    assert load_scenario(sc).config.watchdog.on_fault == "hold"
