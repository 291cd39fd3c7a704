"""Every numeric option of the command line goes through one type (pneuctl.cli.Number): NaN,
inf, out-of-range and non-numbers are refused with one line naming the option, before any
work starts (click's FloatRange lets nan and inf through)."""

from __future__ import annotations

from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from pneuctl.cli import Number, main

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = str(ROOT / "config" / "scenarios" / "torque-step.yaml")


def _one_line(r, option: str, *needles: str) -> str:
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit))
    err = [x for x in r.stderr.splitlines() if x.strip() and not x.startswith(("Usage:", "Try "))]
    assert len(err) == 1, r.stderr
    assert option in err[0], err[0]
    for n in needles:
        assert n in err[0], (n, err[0])
    return err[0]


BAD = ["nan", "NaN", "inf", "-inf", "-1", "1e400", "1e9", "", "5 s", "0x10"]


@pytest.mark.parametrize("value", BAD)
@pytest.mark.parametrize("args, option", [
    (["demo", "--duration"], "--duration"),
    (["doctor", "--seconds"], "--seconds"),
    (["sim", SCENARIO, "--out", "/nonexistent/never-written", "--duration"], "--duration"),
    (["run", "--config", str(ROOT / "config" / "sil.yaml"), "--duration"], "--duration"),
    (["sim", SCENARIO, "--out", "/nonexistent/never-written", "--seed"], "--seed"),
    (["reproduce", "--out", "/nonexistent/never-written", "--jobs"], "--jobs"),
    (["emulate-can", "--config", str(ROOT / "config" / "can-sil.yaml"), "--priority"], "--priority"),
])
def test_bad_numbers_are_one_line_naming_the_option(args, option, value):
    r = CliRunner().invoke(main, args + [value])
    _one_line(r, option)


@pytest.mark.parametrize("value, needle", [
    ("nan", "must be a finite number of seconds in [0.1, 60] (got nan)"),
    ("inf", "(got inf)"),
    ("-5", "(got -5)"),
    ("1e6", "(got 1e6)"),
    ("soon", "must be a number of seconds (got 'soon')"),
])
def test_demo_and_doctor_durations(value, needle):
    for args, option in ((["demo", "--duration", value], "--duration"), (["doctor", "--seconds", value], "--seconds")):
        _one_line(CliRunner().invoke(main, args), option, needle)


def test_integers_are_whole_and_in_range():
    t = Number(0, 99, integer=True)
    assert t.convert("7", None, None) == 7
    for bad in ("7.5", "1e2", "nan", "100", "-1", "seven"):
        with pytest.raises(click.BadParameter):
            t.convert(bad, None, None)


def test_every_numeric_option_uses_number():
    """No option of the CLI takes a number through click's own FLOAT, INT or ranges."""
    loose = []

    def walk(cmd, path):
        for p in cmd.params:
            if isinstance(p.type, (click.types.FloatParamType, click.types.IntParamType)):
                loose.append(f"{path} {p.opts[0]}")
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, f"{path} {name}")
    walk(main, "pneuctl")
    assert not loose, loose


@pytest.mark.parametrize("cmd", [["run", "--config", str(ROOT / "config" / "sil.yaml")],
                                 ["emulate-can", "--config", str(ROOT / "config" / "can-sil.yaml")]])
def test_a_run_duration_beyond_a_week_is_refused_before_it_starts(cmd):
    # 1e300 s started a loop that never ended
    r = CliRunner().invoke(main, cmd + ["--duration", "1e300"])
    _one_line(r, "--duration", "(0, 604800]", "(got 1e300)")
