"""Inputs that could hang or exhaust memory are refused, cleanly and quickly.

Every config file is a regular `*.yaml`/`*.yml` file of at most 256 KiB, checked with
`os.stat` before it is opened (and opened non-blocking), so a FIFO or a device never blocks
and never streams forever; YAML nests at most 32 levels and expands (aliases, merge keys) to
at most 50000 values; an `extends` tree reads at most 64 files; a file that is not a config
is never printed. A hang must fail these tests rather than stall the suite: the cases that
could block run under `deadline()`, which interrupts the blocking call.
"""

from __future__ import annotations

import contextlib
import os
import re
import resource
import signal
import subprocess
import sys
import textwrap
import tracemalloc
from pathlib import Path

import pytest
from click.testing import CliRunner

from hal import registry
from hal.configfile import ECHO_MAX, MAX_DEPTH, MAX_FILE_BYTES, MAX_FILES, MAX_NODES, ConfigError, load_tree
from pneuctl.cli import main
from pneuctl.experiments.scenario import MAX_DURATION, MAX_FAULTS, MAX_PIECES, expanded_duration, expanded_pieces
from pneuctl.runtime.setpoints import Trajectory, TrajectoryProfile

ROOT = Path(__file__).resolve().parents[1]
SIL = ROOT / "config" / "sil.yaml"


@pytest.fixture
def in_tmp(tmp_path, monkeypatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def write(directory: Path, name: str, text: str) -> Path:
    p = directory / name
    p.write_text(textwrap.dedent(text).lstrip("\n"))
    return p


@contextlib.contextmanager
def deadline(seconds: float = 20.0):
    """Fail (instead of hanging forever) when the body blocks longer than `seconds`."""

    def expired(signum, frame):
        raise TimeoutError(f"blocked for more than {seconds} s")

    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def check(*args: str):
    with deadline():
        return CliRunner().invoke(main, ["check-config", *args])


def check_limited(*args: str, cwd: Path, memory: int = 2 << 30) -> subprocess.CompletedProcess:
    """`pneuctl check-config` in a child with a cap on its address space and a timeout, for
    inputs that used to grow without bound: a regression ends in MemoryError or a timeout, not in
    the test run being killed."""

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))

    return subprocess.run([sys.executable, "-m", "pneuctl.cli", "check-config", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=60, preexec_fn=limit)


def one_error(result) -> str:
    """The single stderr line of a refused file (exit 2, no traceback, nothing on stdout)."""
    if isinstance(result, subprocess.CompletedProcess):
        assert result.returncode == 2, (result.returncode, result.stderr[-2000:])
    else:
        assert isinstance(result.exception, SystemExit), result.exc_info
        assert result.exit_code == 2, result.output
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1, lines
    assert "Traceback" not in result.stderr
    return lines[0]


# --- alias and merge-key expansion ("billion laughs") ------------------------------------


def billion_laughs(levels: int = 9) -> str:
    lines = ["driver: sil", 'a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, levels + 1):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def test_alias_bomb_is_refused_in_bounded_memory(in_tmp):
    # 9 levels of 9 aliases: 9^10 ~ 3.5e9 strings if expanded; today's loader grew past 1.4 GB
    write(in_tmp, "bomb.yaml", billion_laughs(9))
    tracemalloc.start()
    try:
        line = one_error(check("bomb.yaml"))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert line == (f"bomb.yaml: holds more than {MAX_NODES} values (YAML aliases and merge keys multiplied "
                    f"out); a config has a few hundred")
    assert peak < 50e6, f"{peak / 1e6:.0f} MB"


def test_merge_key_bomb_is_refused(in_tmp):
    # each level merges the previous one twice: 2^40 keys if flattened
    lines = ["driver: sil", "m0: &m0 {k0: 1, k1: 2}"]
    lines += [f"m{i}: &m{i} {{<<: [*m{i - 1}, *m{i - 1}]}}" for i in range(1, 40)]
    write(in_tmp, "merge.yaml", "\n".join(lines) + "\n")
    assert one_error(check("merge.yaml")).startswith(f"merge.yaml: holds more than {MAX_NODES} values")


def test_alias_expansion_counts_across_the_extends_chain(in_tmp):
    # each file alone is under the bound; together they are not
    third = MAX_NODES // 3 + 10
    body = "notes: [" + ", ".join(["1"] * third) + "]\n"
    write(in_tmp, "a.yaml", "name: a\n" + body)
    write(in_tmp, "b.yaml", "extends: a.yaml\n" + body)
    write(in_tmp, "c.yaml", "extends: b.yaml\ndriver: sil\n" + body)
    with pytest.raises(ConfigError) as ei:
        load_tree(in_tmp / "c.yaml")
    (line,) = ei.value.lines
    assert re.fullmatch(rf"a\.yaml: (line \d+: )?holds more than {MAX_NODES} values together with the files "
                        r"read before it .*", line), line


def test_a_few_shared_aliases_are_fine(in_tmp):
    write(in_tmp, "ok.yaml", """
        driver: sil
        plant:
          valve: &v {leak_fraction: 0.02}
        controller:
          model:
            valve: *v
        """)
    r = check("ok.yaml")
    assert r.exit_code == 0, r.output


def test_recursive_alias_is_refused(in_tmp):
    write(in_tmp, "rec.yaml", "driver: sil\nx: &a [1, *a]\n")
    assert one_error(check("rec.yaml")) == "rec.yaml: line 2: a YAML alias that contains itself"


# --- nesting depth ----------------------------------------------------------------------


@pytest.mark.parametrize("levels", [MAX_DEPTH + 1, 5000, 100_000])
def test_deep_nesting_is_refused_without_recursion_error(in_tmp, levels):
    write(in_tmp, "deep.yaml", "driver: sil\nx: " + "[" * levels + "]" * levels + "\n")
    assert one_error(check("deep.yaml")) == (f"deep.yaml: line 2: nested more than {MAX_DEPTH} levels deep "
                                            f"(aliases included); a config needs fewer than 10")


def test_nesting_through_an_alias_chain_is_refused(in_tmp):
    # no line is indented deeply, but each alias adds a level once expanded
    lines = ["driver: sil", "a0: &a0 [1]"] + [f"a{i}: &a{i} [*a{i - 1}]" for i in range(1, 60)]
    write(in_tmp, "chain.yaml", "\n".join(lines) + "\n")
    assert re.fullmatch(rf"chain\.yaml: line \d+: nested more than {MAX_DEPTH} levels deep .*",
                        one_error(check("chain.yaml")))


def test_nesting_within_the_bound_is_read(in_tmp):
    write(in_tmp, "ok.yaml", "driver: sil\nnotes: " + "[" * (MAX_DEPTH - 2) + "]" * (MAX_DEPTH - 2) + "\n")
    assert load_tree(in_tmp / "ok.yaml").data["driver"] == "sil"


# --- file size --------------------------------------------------------------------------


def test_file_larger_than_the_limit_is_refused_before_reading(in_tmp):
    f = in_tmp / "big.yaml"
    f.write_text("driver: sil\n" + "#" * MAX_FILE_BYTES + "\n")
    size = f.stat().st_size
    assert one_error(check("big.yaml")) == (f"big.yaml: {size} bytes is too large for a config file "
                                           f"(at most 256 KiB = {MAX_FILE_BYTES} bytes)")


def test_many_values_in_a_file_under_the_size_limit_are_refused(in_tmp):
    write(in_tmp, "many.yaml", "driver: sil\nnotes: [" + ", ".join(["1"] * (MAX_NODES + 1)) + "]\n")
    assert re.fullmatch(rf"many\.yaml: line 2: holds more than {MAX_NODES} values .*", one_error(check("many.yaml")))


# --- what `extends` (and the named file) may be ----------------------------------------


def test_extends_dev_zero_is_refused_without_reading_it(in_tmp):
    write(in_tmp, "z.yaml", "extends: /dev/zero\ndriver: sil\n")  # used to read until out of memory
    assert one_error(check_limited("z.yaml", cwd=in_tmp)) == (
        "z.yaml: extends: /dev/zero: is a character device, not a config file")


def test_extends_fifo_is_refused_without_blocking(in_tmp):
    os.mkfifo(in_tmp / "pipe.yaml")  # nobody writes: opening it for reading would block forever
    write(in_tmp, "p.yaml", "extends: pipe.yaml\ndriver: sil\n")
    assert one_error(check("p.yaml")) == "p.yaml: extends: pipe.yaml: is a named pipe (FIFO), not a config file"


def test_named_fifo_is_refused_without_blocking(in_tmp):
    os.mkfifo(in_tmp / "pipe.yaml")
    assert one_error(check("pipe.yaml")) == "pipe.yaml: is a named pipe (FIFO), not a config file"


def test_symlink_to_a_fifo_is_refused_without_blocking(in_tmp):
    os.mkfifo(in_tmp / "pipe")
    (in_tmp / "link.yaml").symlink_to(in_tmp / "pipe")
    write(in_tmp, "p.yaml", "extends: link.yaml\ndriver: sil\n")
    assert one_error(check("p.yaml")) == "p.yaml: extends: link.yaml: is a named pipe (FIFO), not a config file"


def test_extends_directory_is_refused(in_tmp):
    (in_tmp / "base.yaml").mkdir()
    write(in_tmp, "d.yaml", "extends: base.yaml\ndriver: sil\n")
    assert one_error(check("d.yaml")) == "d.yaml: extends: base.yaml: is a directory, not a config file"


SECRET = "root:$6$Zq3v9Tk1$hunter2hunter2hunter2:19000:0:99999:7:::\nbob:hunter3:19000::::::\n"


@pytest.mark.parametrize("target", ["/etc/shadow", "secrets", "secrets.txt", "secrets.conf"])
def test_extends_a_file_without_a_config_name_is_refused_and_not_printed(in_tmp, target):
    if not target.startswith("/"):
        (in_tmp / target).write_text(SECRET)
    write(in_tmp, "rig.yaml", f"extends: {target}\ndriver: sil\n")
    r = check("rig.yaml")
    line = one_error(r)
    if target.startswith("/") and not Path(target).exists():
        assert line == f"rig.yaml: extends: {target}: file not found"
    else:
        assert line == f"rig.yaml: extends: {target}: not a config file: a config file's name ends in .yaml or .yml"
    assert "hunter" not in r.output and "root" not in r.output


def test_symlink_named_yaml_to_another_file_is_refused_and_not_printed(in_tmp):
    (in_tmp / "secrets").write_text("password: hunter2\ndriver: sil\n")
    (in_tmp / "innocent.yaml").symlink_to(in_tmp / "secrets")
    write(in_tmp, "rig.yaml", "extends: innocent.yaml\ndriver: sil\n")
    r = check("rig.yaml")
    assert one_error(r) == (f"rig.yaml: extends: innocent.yaml: not a config file (it is {in_tmp / 'secrets'}): "
                            f"a config file's name ends in .yaml or .yml")
    assert "hunter" not in r.output


def test_yaml_file_that_is_not_a_config_is_refused_as_a_whole_and_not_printed(in_tmp):
    # a YAML document of some other program (netplan, CI, ...) holding secrets
    write(in_tmp, "netplan.yaml", """
        network:
          wifis:
            wlan0:
              access-points:
                home: {password: hunter2}
        token: hunter3
        """)
    write(in_tmp, "rig.yaml", "extends: netplan.yaml\ndriver: sil\n")
    r = check("rig.yaml")
    line = one_error(r)
    assert line.startswith("netplan.yaml: not a config file: none of its 2 top-level keys is one a config has (")
    assert "hunter" not in r.output and "network" not in r.output and "token" not in r.output


def test_unknown_key_with_text_does_not_echo_the_text(in_tmp):
    write(in_tmp, "u.yaml", "driver: sil\npassword: hunter2\n")
    r = check("u.yaml")
    assert one_error(r).startswith("u.yaml: password: unknown key (got text); allowed here: ")
    assert "hunter" not in r.output


def test_echoed_values_and_keys_are_cut(in_tmp):
    long = "x" * 5000
    write(in_tmp, "v.yaml", f"driver: {long}\nplant:\n  valve:\n    area_max: {long}\n    {'k' * 900}: 1\n")
    r = check("v.yaml")
    assert r.exit_code == 2
    lines = r.stderr.splitlines()
    assert len(lines) == 3, lines
    cut = f"'{'x' * (ECHO_MAX - 4)}... (5002 characters)"
    assert lines[0] == f"v.yaml: driver: must be one of {', '.join(registry.available())} (got {cut})"
    assert lines[1] == f"v.yaml: plant.valve.area_max: must be a number (got {cut})"
    assert lines[2].startswith(f"v.yaml: plant.valve.{'k' * (ECHO_MAX - 3)}... (900 characters): unknown key (got 1)")
    assert all(len(line) < 400 for line in lines)


def test_extends_tree_that_reads_too_many_files_is_refused(in_tmp):
    # 20 x 20 bases: 421 reads of two small files
    write(in_tmp, "top.yaml", "extends: [" + ", ".join(["mid.yaml"] * 20) + "]\ndriver: sil\n")
    write(in_tmp, "mid.yaml", "extends: [" + ", ".join(["leaf.yaml"] * 20) + "]\n")
    write(in_tmp, "leaf.yaml", "name: leaf\n")
    # top, then mid and its 20 leaves three times (64 reads): the 4th mid is one too many
    assert one_error(check("top.yaml")) == (f"top.yaml: extends: more than {MAX_FILES} files to read for one config "
                                           f"(bases named more than once count each time)")


def test_yml_suffix_and_symlinked_configs_are_fine(in_tmp):
    write(in_tmp, "base.yml", "driver: sil\n")
    (in_tmp / "alias.yaml").symlink_to(in_tmp / "base.yml")
    write(in_tmp, "rig.yaml", "extends: alias.yaml\n")
    r = check("rig.yaml")
    assert r.exit_code == 0, r.output


# --- scenarios: expanded trajectory length, duration, fault count -----------------------


def scenario(directory: Path, body: str, name: str = "s.yaml") -> Path:
    return write(directory, name, f"name: s\nconfig: {SIL}\n" + textwrap.dedent(body).lstrip("\n"))


def sim(*args: str):
    with deadline():
        return CliRunner().invoke(main, ["sim", *args])


NESTED = """
    duration: 1.0
    trajectory:
      segments:
        - {hold: 0.1}
        - repeat: 100000
          segments:
            - repeat: 100000
              segments: [{move_to: 0.1, duration: 0.1}]
    """


def test_nested_repeat_is_refused_with_the_arithmetic_by_check_config_and_sim(in_tmp):
    # today: check-config said ok, then sim grew past 2 GB expanding 1e10 pieces
    scenario(in_tmp, NESTED)
    expected = ("s.yaml: trajectory.segments: expands to 1 + 100000 x 100000 x 1 = 10000000001 pieces lasting "
                f"1e+09 s, more than the {MAX_PIECES} pieces a run may hold (nested repeats multiply)")
    assert one_error(check("s.yaml")) == expected
    assert one_error(sim("s.yaml", "--out", "out")) == expected
    assert not (in_tmp / "out").exists()


def test_piece_count_formula_with_sums_and_nesting(in_tmp):
    scenario(in_tmp, """
        duration: 1.0
        trajectory:
          segments:
            - {hold: 0.5}
            - repeat: 400
              segments:
                - {move_to: 0.1, duration: 0.25}
                - repeat: 300
                  segments: [{hold: 0.01}, {move_to: 0.0, duration: 0.02}]
        """)
    assert one_error(check("s.yaml")) == (
        "s.yaml: trajectory.segments: expands to 1 + 400 x (1 + 300 x 2) = 240401 pieces lasting 3700.5 s, "
        f"more than the {MAX_PIECES} pieces a run may hold (nested repeats multiply)")


def test_expansion_arithmetic_matches_the_expanded_profile():
    tr = Trajectory.model_validate({"start": 0.1, "segments": [
        {"hold": 0.5}, {"repeat": 3, "segments": [{"move_to": 0.2, "duration": 0.25},
                                                  {"repeat": 4, "segments": [{"hold": 0.125}]}]}]})
    prof = TrajectoryProfile(tr)
    assert expanded_pieces(tr.segments) == len(prof.pieces) == 1 + 3 * (1 + 4)
    assert expanded_duration(tr.segments) == prof.pieces[-1][1] == 0.5 + 3 * (0.25 + 4 * 0.125)


def test_trajectory_at_the_piece_limit_is_accepted(in_tmp):
    scenario(in_tmp, f"""
        duration: 1.0
        trajectory:
          segments:
            - repeat: {MAX_PIECES // 2}
              segments: [{{hold: 0.001}}, {{move_to: 0.0, duration: 0.001}}]
        """)
    r = check("s.yaml")
    assert r.exit_code == 0, r.output


def test_scenario_duration_is_bounded(in_tmp):
    scenario(in_tmp, "duration: 1.0e+9\n")
    assert one_error(check("s.yaml")) == f"s.yaml: duration: must be <= {MAX_DURATION:g} (got 1000000000.0)"


def test_fault_count_and_stall_length_are_bounded(in_tmp):
    faults = "".join(f"  - {{at: {i * 0.001}, kind: timeout, duration: 0}}\n" for i in range(MAX_FAULTS + 1))
    scenario(in_tmp, "duration: 1.0\nfaults:\n" + faults)
    assert one_error(check("s.yaml")) == f"s.yaml: faults: must have at most {MAX_FAULTS} items (got {MAX_FAULTS + 1})"
    scenario(in_tmp, "duration: 1.0\nfaults:\n  - {at: 0.1, kind: stall, duration: 1.0e+300}\n")
    assert one_error(check("s.yaml")) == ("s.yaml: faults.0: a stall blocks read() for at most 60 s (got 1e+300); "
                                         "a driver that stops answering for good is a driver_error")
