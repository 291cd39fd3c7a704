"""`pneuctl check-config FILE`: `ok` and a summary, or one line per error and exit status 2.

Most cases run in-process through click's CliRunner (fast); a few run the installed
console command in a subprocess, which is what a bench engineer types, to check that no
Python traceback ever reaches the terminal for a user error.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from click.testing import CliRunner

from hal.model.params import ValveConfig
from hal.registry import available as available_drivers
from hal.sil.config import SilConfig
from pneuctl.cli import main
from pneuctl.config import Config, config_model

ROOT = Path(__file__).resolve().parents[1]
JOINT = ROOT / "config" / "joint.yaml"
SIL = ROOT / "config" / "sil.yaml"
DRIVERS = ", ".join(available_drivers())

# the message lists the keys the schema accepts there, sorted
TOP_KEYS = ", ".join(sorted(config_model().model_fields))  # the registered drivers' sections too
VALVE_KEYS = ", ".join(sorted(ValveConfig.model_fields))
SIL_KEYS = ", ".join(sorted(SilConfig.model_fields))
assert "driver" in TOP_KEYS and "area_max" in VALVE_KEYS and "seed" in SIL_KEYS


def _pneuctl_command() -> list[str]:
    exe = shutil.which("pneuctl", path=str(Path(sys.executable).parent))
    return [exe] if exe else [sys.executable, "-m", "pneuctl.cli"]


PNEUCTL = _pneuctl_command()


def write(directory: Path, name: str, text: str) -> Path:
    p = directory / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(textwrap.dedent(text).lstrip("\n"))
    return p


@pytest.fixture
def in_tmp(tmp_path, monkeypatch) -> Path:
    """Run in tmp_path so file names in messages are short and predictable."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def check(*args: str):
    return CliRunner().invoke(main, ["check-config", *args])


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run([*PNEUCTL, "check-config", *args], cwd=cwd, capture_output=True, text=True,
                          env=env, timeout=120)


def assert_fails(result, expected: list[str | re.Pattern]) -> list[str]:
    """Exit status 2, nothing on stdout, exactly the expected lines on stderr, no traceback."""
    if isinstance(result, subprocess.CompletedProcess):
        code, out, err = result.returncode, result.stdout, result.stderr
    else:
        code, out, err = result.exit_code, result.stdout, result.stderr
        # the command ended by sys.exit, not by an exception escaping it
        assert isinstance(result.exception, SystemExit), result.exc_info
    assert "Traceback" not in err
    assert code == 2, (code, out, err)
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == len(expected), lines
    for line, exp in zip(lines, expected):
        if isinstance(exp, re.Pattern):
            assert exp.fullmatch(line), (line, exp.pattern)
        else:
            assert line == exp
    return lines


# --- passing configs --------------------------------------------------------------------


def test_sil_yaml_ok_and_summary(monkeypatch):
    monkeypatch.chdir(ROOT)
    r = check("config/sil.yaml")
    assert r.exit_code == 0, r.output
    assert r.stderr == ""
    lines = r.stdout.splitlines()
    assert lines[0] == "ok"
    summary = lines[1:]
    assert 5 <= len(summary) <= 22  # one screen
    by_key = {line.split()[0]: line for line in summary}
    assert by_key["file"].strip() == "file        config/sil.yaml (extends config/joint.yaml)"
    assert by_key["driver"].split() == ["driver", "sil"]
    assert "0.400 ms" in by_key["cycle"] and "2500 Hz" in by_key["cycle"]
    assert "0.522 N m" in by_key["tau_max"]
    assert "r (F_max - F_min)" in by_key["tau_max"]
    assert "18.0 mm" in by_key["tau_max"] and "(34 - 5) N" in by_key["tau_max"]
    assert "39.6 N" in by_key["tension"]
    assert "10 us" in by_key["sil"] and "40 per cycle" in by_key["sil"]


def test_sil_yaml_by_subprocess_from_repo_root():
    r = run_cli("config/sil.yaml", cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    out = r.stdout.splitlines()
    assert out[0] == "ok"
    text = r.stdout
    for needed in ("sil", "0.400 ms", "2500 Hz", "0.522"):
        assert needed in text
    assert re.search(r"^\s+driver\s+sil$", text, re.M)
    assert re.search(r"^\s+cycle\s+0\.400 ms \(2500 Hz\)$", text, re.M)
    assert re.search(r"^\s+tau_max\s+0\.522 N m = r \(F_max - F_min\)", text, re.M)


def test_joint_yaml_is_a_base_file_and_says_driver_is_required(monkeypatch):
    monkeypatch.chdir(ROOT)
    assert_fails(check("config/joint.yaml"), ["config/joint.yaml: driver: required but not given"])


def test_minimal_file_passes_with_defaults(in_tmp):
    write(in_tmp, "min.yaml", "driver: sil\n")
    r = check("min.yaml")
    assert r.exit_code == 0, r.output
    assert r.stdout.splitlines()[0] == "ok"
    assert "file        min.yaml" in r.stdout and "extends" not in r.stdout
    assert "0.522 N m" in r.stdout


def test_summary_follows_the_values(in_tmp):
    write(in_tmp, "rig.yaml", f"""
        extends: {SIL}
        name: bench-2
        loop:
          period: 1.0e-3
        plant:
          tendon:
            force_max: 25.0
        """)
    r = check("rig.yaml")
    assert r.exit_code == 0, r.output
    assert "name        bench-2" in r.stdout
    assert "1.000 ms (1000 Hz)" in r.stdout
    assert f"{0.018 * (25.0 - 5.0):.3f} N m" in r.stdout  # 0.360
    assert "100 per cycle" in r.stdout


# --- error classes, one line each, exit status 2 ----------------------------------------

CASES = {
    # id: ({file name: text}, file to check, expected stderr lines)
    "missing-file": ({}, "nothere.yaml", ["nothere.yaml: file not found"]),
    "yaml-mapping-in-scalar": (
        {"bad.yaml": "driver: sil\nloop:\n  period: 1: 2\n"}, "bad.yaml",
        [re.compile(r"bad\.yaml: line 3, column \d+: YAML syntax error: mapping values are not allowed here")]),
    "yaml-unclosed-bracket": (
        {"bad.yaml": "driver: sil\nplant:\n  valve: [1, 2\n  x: 3\n"}, "bad.yaml",
        [re.compile(r"bad\.yaml: line 4, column \d+: YAML syntax error: .*started on line 3.*")]),
    "yaml-bad-indent": (
        {"bad.yaml": "driver: sil\nplant:\n valve:\n   area_max: 1\n  bad: 2\n"}, "bad.yaml",
        [re.compile(r"bad\.yaml: line 5, column \d+: YAML syntax error: .+")]),
    "yaml-tab": (
        {"bad.yaml": "driver: sil\nloop:\n\tperiod: 1.0e-3\n"}, "bad.yaml",
        [re.compile(r"bad\.yaml: line 3, column \d+: YAML syntax error: .*'\\t'.*")]),
    "yaml-unclosed-quote": (
        {"bad.yaml": 'driver: sil\nname: "abc\n'}, "bad.yaml",
        [re.compile(r"bad\.yaml: line \d, column \d+: YAML syntax error: .*quoted scalar.*line 2.*")]),
    "yaml-two-documents": (
        {"bad.yaml": "driver: sil\n---\nloop: {}\n"}, "bad.yaml",
        [re.compile(r"bad\.yaml: line 2, column 1: YAML syntax error: expected a single document.*")]),
    "yaml-undefined-alias": (
        {"bad.yaml": "driver: sil\nplant: *nothere\n"}, "bad.yaml",
        [re.compile(r"bad\.yaml: line 2, column \d+: YAML syntax error: .*alias 'nothere'.*")]),
    "not-utf8": ({"bin.yaml": None}, "bin.yaml", ["bin.yaml: not a UTF-8 text file (byte 0)"]),
    "key-not-text": ({"k.yaml": "driver: sil\n1: 2\n"}, "k.yaml",
                     ["k.yaml: line 2: top level: keys must be text (got 1)"]),
    # wrong types
    "string-for-number": (
        {"t.yaml": "driver: sil\nplant:\n  valve:\n    area_max: abc\n"}, "t.yaml",
        ["t.yaml: plant.valve.area_max: must be a number (got 'abc')"]),
    "number-with-its-unit": (
        {"t.yaml": "driver: sil\nplant:\n  gas:\n    p_supply: 7 bar\n"}, "t.yaml",
        ["t.yaml: plant.gas.p_supply: must be a number (got '7 bar'); write the value in SI units without a "
         "unit name (Pa, m, s, kg, N, N m, rad)"]),
    "mapping-for-number": (
        {"t.yaml": "driver: sil\nloop:\n  period:\n    value: 4.0e-4\n"}, "t.yaml",
        ["t.yaml: loop.period: must be a number (got a mapping)"]),
    "list-for-number": (
        {"t.yaml": "driver: sil\nloop:\n  period: [4.0e-4]\n"}, "t.yaml",
        ["t.yaml: loop.period: must be a number (got a list)"]),
    "fraction-for-whole-number": (
        {"t.yaml": "driver: sil\nsil:\n  seed: 1.5\n"}, "t.yaml",
        ["t.yaml: sil.seed: must be a whole number (got 1.5)"]),
    "number-for-section": (
        {"t.yaml": "driver: sil\nloop: 4.0e-4\n"}, "t.yaml",
        ["t.yaml: loop: must be a mapping of keys (got 0.0004)"]),
    "empty-section": (
        {"t.yaml": "driver: sil\nplant:\n"}, "t.yaml",
        ["t.yaml: plant: must be a mapping of keys (got None)"]),
    "number-for-text": ({"t.yaml": "driver: 5\n"}, "t.yaml", ["t.yaml: driver: must be text (got 5)"]),
    "text-for-bool": (
        {"t.yaml": "driver: sil\nsil:\n  contact:\n    enabled: maybe\n"}, "t.yaml",
        ["t.yaml: sil.contact.enabled: must be true or false (got 'maybe')"]),
    # out of range
    "gt-0": (
        {"r.yaml": "driver: sil\nplant:\n  valve:\n    area_max: -2.0e-6\n"}, "r.yaml",
        ["r.yaml: plant.valve.area_max: must be > 0 (got -2e-06)"]),
    "le": ({"r.yaml": "driver: sil\nloop:\n  period: 0.5\n"}, "r.yaml",
           ["r.yaml: loop.period: must be <= 0.1 (got 0.5)"]),
    "lt": (
        {"r.yaml": "driver: sil\nplant:\n  gas:\n    kappa: 2.5\n"}, "r.yaml",
        ["r.yaml: plant.gas.kappa: must be < 2 (got 2.5)"]),
    "ge": ({"r.yaml": "driver: sil\nsil:\n  seed: -1\n"}, "r.yaml", ["r.yaml: sil.seed: must be >= 0 (got -1)"]),
    # unknown keys
    "unknown-top-level": (
        {"u.yaml": "driver: sil\nloops:\n  period: 4.0e-4\n"}, "u.yaml",
        [f"u.yaml: loops: unknown key (got a mapping); allowed here: {TOP_KEYS}"]),
    "unknown-nested": (
        {"u.yaml": "driver: sil\nplant:\n  valve:\n    area_mx: 2.0e-6\n"}, "u.yaml",
        [f"u.yaml: plant.valve.area_mx: unknown key (got 2e-06); allowed here: {VALVE_KEYS}"]),
    "unknown-in-optional-section": (
        {"u.yaml": "driver: sil\nsil:\n  sed: 3\n"}, "u.yaml",
        [f"u.yaml: sil.sed: unknown key (got 3); allowed here: {SIL_KEYS}"]),
    # extends
    "extends-loop": (
        {"a.yaml": "extends: b.yaml\ndriver: sil\n", "b.yaml": "extends: a.yaml\n"}, "a.yaml",
        ["b.yaml: extends: loop a.yaml -> b.yaml -> a.yaml"]),
    "extends-self": ({"self.yaml": "extends: self.yaml\ndriver: sil\n"}, "self.yaml",
                     ["self.yaml: extends: loop self.yaml -> self.yaml"]),
    "extends-missing": ({"rig.yaml": "extends: nothere.yaml\ndriver: sil\n"}, "rig.yaml",
                        ["rig.yaml: extends: nothere.yaml: file not found"]),
    "extends-missing-in-list": (
        {"rig.yaml": "extends: [base.yaml, nothere.yaml]\n", "base.yaml": "driver: sil\n"}, "rig.yaml",
        ["rig.yaml: extends: nothere.yaml: file not found"]),
    "extends-missing-two-levels-down": (
        {"rig.yaml": "extends: base.yaml\n", "base.yaml": "extends: gone.yaml\ndriver: sil\n"}, "rig.yaml",
        ["base.yaml: extends: gone.yaml: file not found"]),
    "extends-not-a-name": ({"rig.yaml": "extends: 5\ndriver: sil\n"}, "rig.yaml",
                           ["rig.yaml: extends: must be a file name or a list of file names (got 5)"]),
    # duplicate keys
    "duplicate-nested": (
        {"d.yaml": "driver: sil\nloop:\n  period: 1.0e-3\n  period: 2.0e-3\n"}, "d.yaml",
        ["d.yaml: line 4: loop.period: duplicate key (first given on line 3)"]),
    "duplicate-top-level": (
        {"d.yaml": "driver: sil\nname: a\n\ndriver: sil\n"}, "d.yaml",
        ["d.yaml: line 4: driver: duplicate key (first given on line 1)"]),
    # cross-field rules
    "top-level-list": ({"l.yaml": "- driver\n- sil\n"}, "l.yaml",
                       ["l.yaml: top level must be a mapping of sections (got list)"]),
    "top-level-scalar": ({"l.yaml": "driver sil\n"}, "l.yaml",
                         ["l.yaml: top level must be a mapping of sections (got str)"]),
    "unknown-driver": ({"v.yaml": "driver: can2\n"}, "v.yaml",
                       [f"v.yaml: driver: must be one of {DRIVERS} (got 'can2')"]),
    "empty-file": ({"e.yaml": "# nothing yet\n"}, "e.yaml", ["e.yaml: driver: required but not given"]),
}


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_error_class(in_tmp, case):
    files, target, expected = CASES[case]
    for name, text in files.items():
        if text is None:
            (in_tmp / name).write_bytes(b"\xff\xfe\x00driver: sil\n")
        else:
            write(in_tmp, name, text)
    assert_fails(check(target), expected)


def test_directory_instead_of_file(in_tmp):
    (in_tmp / "config").mkdir()
    assert_fails(check("config"), ["config: is a directory, not a config file"])


def test_yaml_error_names_the_line(in_tmp):
    # the spec: a syntax error message contains the line number
    write(in_tmp, "bad.yaml", "driver: sil\n\n\n\nloop:\n  period: 4.0e-4\n   oops: [\n")
    (line,) = assert_fails(check("bad.yaml"), [re.compile(r"bad\.yaml: line \d+, .*")])
    assert re.search(r"\bline 7\b", line)


# --- cross-field rules ------------------------------------------------------------------

def _plant(section: str, body: str) -> str:
    return "driver: sil\nplant:\n  " + section + ":\n" + textwrap.indent(textwrap.dedent(body), "    ")


@pytest.mark.parametrize("fmin, fmax", [(40.0, 30.0), (20.0, 20.0)])
def test_force_min_not_below_force_max(in_tmp, fmin, fmax):
    write(in_tmp, "x.yaml", _plant("tendon", f"force_min: {fmin}\nforce_max: {fmax}\n"))
    (line,) = assert_fails(check("x.yaml"), [re.compile(r"x\.yaml: plant: .*")])
    assert "force_min must be below" in line and "force_max" in line
    assert f"{fmin} >= {fmax}" in line


def test_force_max_above_what_the_cylinder_can_pull(in_tmp):
    write(in_tmp, "x.yaml", _plant("tendon", "force_max: 45.0\n"))
    (line,) = assert_fails(check("x.yaml"), [re.compile(r"x\.yaml: plant: .*")])
    assert "force_max must be below" in line
    assert "39.6 N" in line  # what the cylinder can make at supply pressure
    assert "45.0" in line


def test_force_max_limit_moves_with_the_supply_pressure(in_tmp):
    # 34 N is fine at 6 bar gauge, but not at 4 bar gauge
    write(in_tmp, "x.yaml", _plant("gas", "p_supply: 5.013e+5\n"))
    (line,) = assert_fails(check("x.yaml"), [re.compile(r"x\.yaml: plant: .*force_max.*")])
    assert "34.0" in line


@pytest.mark.parametrize("rod", [0.02, 0.01])
def test_rod_not_thinner_than_bore(in_tmp, rod):
    write(in_tmp, "x.yaml", _plant("cylinder", f"bore: 0.010\nrod: {rod}\n"))
    (line,) = assert_fails(check("x.yaml"), [re.compile(r"x\.yaml: plant\.cylinder: .*")])
    assert "rod must be thinner than bore" in line
    assert f"rod {rod} >= bore 0.01" in line


@pytest.mark.parametrize("p_supply", [1.0e5, 1.013e5])
def test_supply_not_above_atmosphere(in_tmp, p_supply):
    write(in_tmp, "x.yaml", _plant("gas", f"p_supply: {p_supply}\n"))
    (line,) = assert_fails(check("x.yaml"), [re.compile(r"x\.yaml: plant\.gas: .*")])
    assert "p_supply must be above p_atm" in line
    assert f"{p_supply} <= 101300.0" in line


def test_sil_step_must_divide_loop_period(in_tmp):
    write(in_tmp, "x.yaml", "driver: sil\nloop:\n  period: 4.0e-4\nsil:\n  step: 3.0e-5\n")
    (line,) = assert_fails(check("x.yaml"), [re.compile(r"x\.yaml: .*")])
    assert line.startswith("x.yaml: sil.step: must divide loop.period into whole sub-steps")
    assert "3e-05" in line and "0.0004" in line


def test_sil_step_that_divides_loop_period_passes(in_tmp):
    write(in_tmp, "x.yaml", "driver: sil\nloop:\n  period: 4.0e-4\nsil:\n  step: 2.0e-5\n")
    r = check("x.yaml")
    assert r.exit_code == 0, r.output
    assert "20 per cycle" in r.stdout


def test_unknown_driver_lists_the_allowed_drivers(in_tmp):
    write(in_tmp, "x.yaml", "driver: daqmxx\n")
    (line,) = assert_fails(check("x.yaml"), [re.compile(r"x\.yaml: driver: .*")])
    for name in available_drivers():
        assert name in line
    assert "'daqmxx'" in line


# --- several errors, and which file is blamed -------------------------------------------


def test_several_errors_give_several_lines(in_tmp):
    write(in_tmp, "x.yaml", """
        driver: sil
        loop:
          period: -1
        plant:
          valve:
            area_max: -1
            area_mx: 2
          link:
            mass: heavy
        """)
    assert_fails(check("x.yaml"), [
        "x.yaml: loop.period: must be > 0 (got -1)",
        "x.yaml: plant.valve.area_max: must be > 0 (got -1)",
        f"x.yaml: plant.valve.area_mx: unknown key (got 2); allowed here: {VALVE_KEYS}",
        "x.yaml: plant.link.mass: must be a number (got 'heavy')",
    ])


def test_error_in_inherited_value_names_the_base_file(in_tmp):
    write(in_tmp, "base.yaml", """
        plant:
          valve:
            area_max: -1.0e-6
            area_mx: 1
        """)
    write(in_tmp, "rig.yaml", """
        extends: base.yaml
        driver: sil
        loop:
          period: 0
        plant:
          valve:
            u_center: 5.0
        """)
    assert_fails(check("rig.yaml"), [
        "rig.yaml: loop.period: must be > 0 (got 0)",
        "base.yaml: plant.valve.area_max: must be > 0 (got -1e-06)",
        f"base.yaml: plant.valve.area_mx: unknown key (got 1); allowed here: {VALVE_KEYS}",
    ])


def test_bad_value_set_by_the_extending_file_names_that_file(in_tmp):
    write(in_tmp, "joint.yaml", JOINT.read_text())
    write(in_tmp, "rig.yaml", "extends: joint.yaml\ndriver: sil\nplant:\n  link:\n    inertia: -3.0e-4\n")
    assert_fails(check("rig.yaml"), ["rig.yaml: plant.link.inertia: must be > 0 (got -0.0003)"])


def test_extending_file_can_repair_a_bad_base_value(in_tmp):
    write(in_tmp, "base.yaml", "driver: sil\nloop:\n  period: -1\n")
    write(in_tmp, "rig.yaml", "extends: base.yaml\nloop:\n  period: 4.0e-4\n")
    r = check("rig.yaml")
    assert r.exit_code == 0, r.output
    assert "file        rig.yaml (extends base.yaml)" in r.stdout


def test_error_two_levels_down_names_the_deepest_file(in_tmp):
    write(in_tmp, "c.yaml", "plant:\n  tendon:\n    force_min: -5\n")
    write(in_tmp, "b.yaml", "extends: c.yaml\nloop:\n  period: 4.0e-4\n")
    write(in_tmp, "a.yaml", "extends: b.yaml\ndriver: sil\n")
    assert_fails(check("a.yaml"), ["c.yaml: plant.tendon.force_min: must be > 0 (got -5)"])


def test_later_base_in_list_is_blamed_for_the_value_it_gave(in_tmp):
    write(in_tmp, "a.yaml", "loop:\n  period: 2.0\n")
    write(in_tmp, "b.yaml", "loop:\n  period: 3.0\n")
    write(in_tmp, "rig.yaml", "extends: [a.yaml, b.yaml]\ndriver: sil\n")
    assert_fails(check("rig.yaml"), ["b.yaml: loop.period: must be <= 0.1 (got 3.0)"])


def test_missing_driver_in_a_rig_file_blames_the_rig_file(in_tmp):
    write(in_tmp, "joint.yaml", JOINT.read_text())
    write(in_tmp, "rig.yaml", "extends: joint.yaml\nname: bench\n")
    assert_fails(check("rig.yaml"), ["rig.yaml: driver: required but not given"])


def test_yaml_errors_in_a_base_file_name_the_base(in_tmp):
    write(in_tmp, "base.yaml", "loop:\n  period: 1.0e-3\n  period: 2.0e-3\n")
    write(in_tmp, "rig.yaml", "extends: base.yaml\ndriver: sil\n")
    assert_fails(check("rig.yaml"), ["base.yaml: line 3: loop.period: duplicate key (first given on line 2)"])


# --- the real console command -----------------------------------------------------------


def test_subprocess_area_max_via_absolute_extends(tmp_path):
    write(tmp_path, "rig.yaml", f"""
        extends: {JOINT}
        driver: sil
        plant:
          valve:
            area_max: -2.0e-6
        """)
    assert_fails(run_cli("rig.yaml", cwd=tmp_path), ["rig.yaml: plant.valve.area_max: must be > 0 (got -2e-06)"])


def test_subprocess_area_max_via_copied_base(tmp_path):
    (tmp_path / "config").mkdir()
    shutil.copy(JOINT, tmp_path / "config" / "joint.yaml")
    write(tmp_path, "config/x.yaml", """
        extends: joint.yaml
        driver: sil
        plant:
          valve:
            area_max: -2.0e-6
        """)
    assert_fails(run_cli("config/x.yaml", cwd=tmp_path),
                 ["config/x.yaml: plant.valve.area_max: must be > 0 (got -2e-06)"])


def test_subprocess_file_outside_the_cwd_is_named_as_given(tmp_path):
    f = write(tmp_path, "rig.yaml", f"extends: {JOINT}\ndriver: sil\nplant:\n  valve:\n    area_max: -2.0e-6\n")
    assert_fails(run_cli(str(f), cwd=ROOT), [f"{f}: plant.valve.area_max: must be > 0 (got -2e-06)"])


@pytest.mark.parametrize("files, target, expected", [
    ({}, "nothere.yaml", ["nothere.yaml: file not found"]),
    ({"bad.yaml": "driver: sil\nloop: [1, 2\n"}, "bad.yaml",
     [re.compile(r"bad\.yaml: line 3, column \d+: YAML syntax error: .+")]),
    ({"a.yaml": "extends: b.yaml\ndriver: sil\n", "b.yaml": "extends: a.yaml\n"}, "a.yaml",
     ["b.yaml: extends: loop a.yaml -> b.yaml -> a.yaml"]),
    ({"l.yaml": "- 1\n- 2\n"}, "l.yaml", ["l.yaml: top level must be a mapping of sections (got list)"]),
    ({"x.yaml": "driver: sil\nplant:\n  cylinder:\n    rod: 0.02\n"}, "x.yaml",
     [re.compile(r"x\.yaml: plant\.cylinder: rod must be thinner than bore .*")]),
], ids=["missing", "yaml", "loop", "list", "rod"])
def test_subprocess_errors_without_traceback(tmp_path, files, target, expected):
    for name, text in files.items():
        write(tmp_path, name, text)
    assert_fails(run_cli(target, cwd=tmp_path), expected)


def test_subprocess_directory(tmp_path):
    (tmp_path / "cfgdir").mkdir()
    assert_fails(run_cli("cfgdir", cwd=tmp_path), ["cfgdir: is a directory, not a config file"])


def test_subprocess_binary_file(tmp_path):
    (tmp_path / "x.yaml").write_bytes(bytes(range(256)))
    r = run_cli("x.yaml", cwd=tmp_path)
    assert_fails(r, [re.compile(r"x\.yaml: .+")])


@pytest.mark.parametrize("section, key", [("valve", "area_max"), ("gas", "gas_constant")])
def test_infinite_values_are_rejected(in_tmp, section, key):
    write(in_tmp, "x.yaml", _plant(section, f"{key}: .inf\n"))
    assert_fails(check("x.yaml"), [re.compile(rf"x\.yaml: plant\.{section}\.{key}: .*\binf\b.*")])


@pytest.mark.parametrize("scenario",
                         sorted((Path(__file__).resolve().parents[1] / "config" / "scenarios").glob("*.yaml")),
                         ids=lambda p: p.stem)
def test_check_config_accepts_every_shipped_scenario(scenario):
    r = CliRunner().invoke(main, ["check-config", str(scenario)])
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    assert lines[0] == "ok"
    assert lines[1].strip().startswith(f"scenario    {scenario.stem}:")
    assert any(re.fullmatch(r"  driver      (sil|can-emulated)", line) for line in lines)  # a simulated plant


def test_check_config_on_a_bad_scenario_names_the_scenario_field(tmp_path):
    base = Path(__file__).resolve().parents[1] / "config" / "sil.yaml"
    f = tmp_path / "s.yaml"
    f.write_text(f"name: s\nconfig: {base}\nduration: 1.0\ncommands:\n  - {{at: 0.5, command: 'set torqe 1'}}\n")
    r = CliRunner().invoke(main, ["check-config", str(f)])
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "commands.0.command" in lines[0] and "'torqe'" in lines[0], lines
    assert "Traceback" not in r.stderr


# --- a config where a scenario is expected, and the reverse: one line that says which ------


SCENARIO = ROOT / "config" / "scenarios" / "contact-loss.yaml"


def test_scenario_only_keys_follow_the_scenario_schema():
    from pneuctl.config import SCENARIO_ONLY_KEYS
    from pneuctl.experiments.scenario import Scenario

    assert SCENARIO_ONLY_KEYS == set(Scenario.model_fields) - set(Config.model_fields)


def test_sim_given_a_config_says_a_scenario_was_expected(monkeypatch, tmp_path):
    monkeypatch.chdir(ROOT)
    r = CliRunner().invoke(main, ["sim", "config/sil.yaml", "--out", str(tmp_path / "out")])
    assert_fails(r, ["config/sil.yaml: this is a config file (it has driver, plant, loop, ...), but a scenario "
                     "is expected here (a scenario names its config and a duration, see config/scenarios); run a "
                     "config with `pneuctl run --config config/sil.yaml`"])


@pytest.mark.parametrize("command", [["run", "--config"], ["demo", "--config"]])
def test_run_given_a_scenario_says_a_config_was_expected(monkeypatch, command):
    monkeypatch.chdir(ROOT)
    name = "config/scenarios/contact-loss.yaml"
    r = CliRunner().invoke(main, [*command, name])
    assert_fails(r, [f"{name}: this is a scenario (it has config, duration, overrides, ...), but a config file "
                     f"is expected here; run a scenario with `pneuctl sim {name}`"])


def test_extends_or_scenario_config_naming_a_scenario_says_a_config_was_expected(in_tmp):
    write(in_tmp, "rig.yaml", f"extends: {SCENARIO}\ndriver: sil\n")
    assert_fails(check("rig.yaml"), [
        f"{SCENARIO}: this is a scenario (it has config, duration, overrides, ...), but a config file is "
        f"expected here; a config names its driver and sets sections such as plant and sil"])
    write(in_tmp, "s.yaml", f"name: s\nconfig: {SCENARIO}\nduration: 1.0\n")
    assert_fails(check("s.yaml"), [
        f"{SCENARIO}: this is a scenario (it has config, duration, overrides, ...), but a config file is "
        f"expected here; a config names its driver and sets sections such as plant and sil"])


def test_scenario_missing_its_duration_is_still_checked_as_a_scenario(in_tmp):
    write(in_tmp, "s.yaml", f"name: s\nconfig: {SIL}\n")
    assert_fails(check("s.yaml"), ["s.yaml: duration: required but not given"])


def test_placeholder_channel_names_are_warned_about_by_file_line_and_key(in_tmp):
    r = CliRunner().invoke(main, ["check-config", str(ROOT / "config" / "rig.yaml")])
    assert r.exit_code == 0 and r.stdout.startswith("ok"), r.output
    warned = [x for x in r.stderr.splitlines() if x.startswith("warning: ")]
    keys = [x.split(": ")[3] for x in warned]
    assert keys == ["daqmx.pressure.channels.p11", "daqmx.pressure.channels.p12", "daqmx.pressure.channels.p21",
                    "daqmx.pressure.channels.p22", "daqmx.encoders.x1.counter", "daqmx.encoders.x2.counter",
                    "daqmx.valves.channels.u1", "daqmx.valves.channels.u2"], warned
    rig_lines = (ROOT / "config" / "rig.yaml").read_text().splitlines()
    for w in warned:  # each names the line that holds the value and its mark
        line = int(w.split(": ")[2].split()[1])
        assert "PLACEHOLDER" in rig_lines[line - 1] and w.split(": ")[4].strip("'").split("'")[0] in rig_lines[line - 1]
    # a rig's own file that sets them is not warned about; the simulated device takes any name
    own = write(in_tmp, "my-rig.yaml", f"""
        extends: {ROOT / 'config' / 'rig.yaml'}
        daqmx:
          pressure: {{channels: {{p11: PXI1Slot2/ai0, p12: PXI1Slot2/ai1, p21: PXI1Slot2/ai2, p22: PXI1Slot2/ai3}}}}
          encoders: {{x1: {{counter: PXI1Slot2/ctr0}}, x2: {{counter: PXI1Slot2/ctr1}}}}
        """)
    r = CliRunner().invoke(main, ["check-config", str(own)])
    assert r.exit_code == 0, r.output
    left = [x.split(": ")[3] for x in r.stderr.splitlines() if x.startswith("warning: ")]
    assert left == ["daqmx.valves.channels.u1", "daqmx.valves.channels.u2"]
    r = CliRunner().invoke(main, ["check-config", str(ROOT / "config" / "rig-sim.yaml")])
    assert r.exit_code == 0 and "warning" not in r.stderr, r.output
