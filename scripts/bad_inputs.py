#!/usr/bin/env python3
"""Bad and hostile inputs, tried per surface as a new user and an adversary would, each
classified by what the person at the terminal sees. Prints one table row per surface and
class of input:

    clean      refused with one line (exit status 1-3, no traceback), or accepted where
               accepting is right
    silent     accepted (exit 0) though it had to be refused
    traceback  a Python traceback (or an uncaught exception) reached the terminal
    hang       no answer within the case's timeout (the case is killed)
    unclear    refused, but with several lines of error or another exit status

The commands run in-process through click's CliRunner, each in a forked child (so a hang is
killed and a crash stays a crash of that case); the operator cases talk to a real `pneuctl run`
(the sil driver, real time, on a private Unix socket) and check at the end that the loop never
faulted and kept its timing.

    .venv/bin/python scripts/bad_inputs.py                  # every surface
    .venv/bin/python scripts/bad_inputs.py --surface files  # one
    .venv/bin/python scripts/bad_inputs.py --failures       # also each case that was not clean
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import stat
import subprocess
import sys
import tempfile
import textwrap
import time
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
SIL = CONFIG / "sil.yaml"
RIG = CONFIG / "rig.yaml"
RIG_SIM = CONFIG / "rig-sim.yaml"
CAN_SIL = CONFIG / "can-sil.yaml"
TORQUE_STEP = CONFIG / "scenarios" / "torque-step.yaml"
ERROR_NOISE = ("Usage:", "Try ", "simulating", "Aborted")


@dataclass
class Case:
    surface: str
    klass: str
    name: str
    argv: Callable[[Path], list[str]] | list[str]
    expect: str = "refuse"  # refuse | accept | fault (exit 3)
    timeout: float = 30.0
    setup: Callable[[Path], None] | None = None
    check: Callable[[Path, dict], str | None] | None = None  # extra judgement after the command


@dataclass
class Outcome:
    case: Case
    verdict: str
    detail: str = ""


# --- running one case ------------------------------------------------------------------------
def _invoke(argv: list[str]) -> dict:
    from click.testing import CliRunner

    from pneuctl.cli import main

    r = CliRunner().invoke(main, argv, catch_exceptions=True)
    exc = r.exception
    crashed = exc is not None and not isinstance(exc, SystemExit)
    out = r.stdout + r.stderr
    return {"code": r.exit_code, "stderr": r.stderr, "stdout": r.stdout,
            "traceback": crashed or "Traceback (most recent call last)" in out,
            "exc": f"{type(exc).__name__}: {exc}"[:200] if crashed else ""}


def run_case(case: Case, tmp: Path) -> Outcome:
    work = Path(tempfile.mkdtemp(dir=tmp))
    try:
        if case.setup:
            case.setup(work)
        argv = case.argv(work) if callable(case.argv) else list(case.argv)
    except Exception as e:  # a broken case is the harness's fault: say so, do not hide it
        return Outcome(case, "harness", f"set-up failed: {type(e).__name__}: {e}")
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: run the command, send what it saw, leave without clean-up
        os.close(r)
        try:
            os.chdir(work)
            # what child processes (the operator server, an emulator) print reaches the terminal too
            fd = os.open(work / ".children.out", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            res = _invoke(argv)
            children = (work / ".children.out").read_text(errors="replace")
            if "Traceback (most recent call last)" in children:
                res["traceback"] = True
                res["exc"] = res["exc"] or "a child process: " + children.strip().splitlines()[-1][:160]
        except BaseException as e:  # noqa: BLE001 - whatever escapes is the verdict
            res = {"code": -1, "stderr": "", "stdout": "", "traceback": True, "exc": repr(e)[:200]}
        os.write(w, json.dumps(res).encode())
        os._exit(0)
    os.close(w)
    deadline = time.monotonic() + case.timeout
    chunks = []
    os.set_blocking(r, False)
    while True:
        try:
            b = os.read(r, 1 << 16)
            if b:
                chunks.append(b)
                continue
            break
        except BlockingIOError:
            pass
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            os.close(r)
            return Outcome(case, "hang", f"no answer in {case.timeout:g} s")
        time.sleep(0.01)
    os.close(r)
    os.waitpid(pid, 0)
    try:
        res = json.loads(b"".join(chunks) or b"{}")
    except json.JSONDecodeError:
        return Outcome(case, "traceback", "the child died without an answer")
    return judge(case, res, work, argv)


def judge(case: Case, res: dict, work: Path, argv: list[str]) -> Outcome:
    if not res:
        return Outcome(case, "traceback", "the child died without an answer")
    errs = [x for x in res["stderr"].splitlines() if x.strip() and not x.startswith(ERROR_NOISE)]
    first = errs[0] if errs else res["stdout"].strip().splitlines()[-1:] and res["stdout"].strip().splitlines()[-1]
    if res["traceback"]:
        return Outcome(case, "traceback", res["exc"] or str(first))
    code = res["code"]
    extra = case.check(work, res) if case.check else None
    if case.expect == "accept":
        if code != 0:
            return Outcome(case, "unclear", f"refused a good input: exit {code}: {first}")
        return Outcome(case, "clean" if extra is None else "silent", extra or "")
    if case.expect == "fault":
        if code == 0:
            return Outcome(case, "silent", "exit 0 although a fault latched")
        return Outcome(case, "clean" if code == 3 else "unclear", f"exit {code}: {first}")
    if code == 0:
        return Outcome(case, "silent", f"exit 0: {str(first)[:120]}")
    if extra is not None:
        return Outcome(case, "silent", extra)
    # check-config reports every problem of a file, one line each
    several = len(errs) >= 1 and argv[:1] == ["check-config"]
    if code not in (1, 2, 3) or (len(errs) != 1 and not several):
        return Outcome(case, "unclear", f"exit {code}, {len(errs)} error lines: {' | '.join(errs)[:200]}")
    return Outcome(case, "clean", errs[0][:160])


# --- helpers for the cases ---------------------------------------------------------------------
def overlay(base: Path, text: str, name: str = "c.yaml") -> Callable[[Path], list[str]]:
    """check-config of a file that extends `base` and adds `text`."""
    def argv(work: Path) -> list[str]:
        p = work / name
        p.write_text(f"extends: {base}\n" + textwrap.dedent(text).lstrip("\n"))
        return ["check-config", str(p)]
    return argv


def raw_file(content: bytes, name: str = "c.yaml") -> Callable[[Path], list[str]]:
    def argv(work: Path) -> list[str]:
        (work / name).write_bytes(content)
        return ["check-config", str(work / name)]
    return argv


def scenario(text: str) -> Callable[[Path], list[str]]:
    def argv(work: Path) -> list[str]:
        p = work / "s.yaml"
        p.write_text(f"name: bad\nconfig: {SIL}\n" + textwrap.dedent(text).lstrip("\n"))
        return ["check-config", str(p)]
    return argv


def scenario_sim(text: str, duration: str | None = None) -> Callable[[Path], list[str]]:
    def argv(work: Path) -> list[str]:
        p = work / "s.yaml"
        p.write_text(f"name: bad\nconfig: {SIL}\n" + textwrap.dedent(text).lstrip("\n"))
        return ["sim", str(p), "--out", str(work / "out")] + (["--duration", duration] if duration else [])
    return argv


def recording(work: Path) -> Path:
    """A short recording made by `pneuctl sim` in `work/rec`."""
    from click.testing import CliRunner

    from pneuctl.cli import main

    r = CliRunner().invoke(main, ["sim", str(TORQUE_STEP), "--out", str(work / "rec"), "--duration", "0.05"])
    if r.exit_code != 0:
        raise RuntimeError(f"sim for a recording failed: {r.output[-300:]}")
    return work / "rec"


def intact(*names: str) -> Callable[[Path, dict], str | None]:
    """After the command: the recording's files are still what they were."""
    def check(work: Path, res: dict) -> str | None:
        from pneuctl.recording.telemetry import load

        try:
            load(work / "rec")
        except Exception as e:  # noqa: BLE001
            return f"the recording was damaged: {type(e).__name__}: {str(e)[:80]}"
        ev = work / "rec" / "events.jsonl"
        if ev.exists():
            for line in ev.read_bytes().splitlines():
                try:
                    json.loads(line)
                except (json.JSONDecodeError, UnicodeDecodeError):
                    return "events.jsonl was overwritten"
        return None
    return check


def nothing_in(path: str) -> Callable[[Path, dict], str | None]:
    def check(work: Path, res: dict) -> str | None:
        p = work / path
        if p.exists() and (not p.is_dir() or any(p.iterdir())):
            return f"{path} was written although the command was refused"
        return None
    return check


def cwd_untouched(work: Path, res: dict) -> str | None:
    spill = [p.name for p in work.iterdir() if p.name not in ("s.yaml", "c.yaml", "rec", ".children.out")]
    return f"wrote into the current directory: {spill}" if spill else None


def mkfifo(name: str) -> Callable[[Path], None]:
    return lambda work: os.mkfifo(work / name)


HEADER_EDITS: dict[str, Callable[[dict], object]] = {
    "no channels": lambda h: h.pop("channels"),
    "no format": lambda h: h.pop("format"),
    "format version 99": lambda h: h.update(format_version=99),
    "channels not a list": lambda h: h.update(channels="t"),
    "a channel without a name": lambda h: h["channels"][0].pop("name"),
    "a bad dtype": lambda h: h["channels"][1].update(dtype="<q9"),
    "an object dtype": lambda h: h["channels"][1].update(dtype="O"),
    "no channels at all": lambda h: h.update(channels=[]),
    "period 0": lambda h: h.update(period=0),
    "period nan": lambda h: h.update(period=float("nan")),
    "period text": lambda h: h.update(period="fast"),
    "state names a list": lambda h: h.update(state_names=[1, 2]),
    "state names not numbers": lambda h: h.update(state_names={"x": "TRACKING"}),
    "every field text": lambda h: h.update({k: "x" for k in list(h)}),
}


def damage(how: str) -> Callable[[Path], None]:
    def setup(work: Path) -> None:
        rec = recording(work)
        tel = rec / "telemetry"
        b = tel.read_bytes()
        n = int.from_bytes(b[8:16], "little")
        if how == "truncated-row":
            tel.write_bytes(b[:len(b) - 7])
        elif how == "header-cut":
            tel.write_bytes(b[:16 + n // 2])
        elif how == "zero-size":
            tel.write_bytes(b"")
        elif how == "magic":
            tel.write_bytes(b"XXXXXXXX" + b[8:])
        elif how == "header-not-object":
            h = b"[1, 2, 3]"
            tel.write_bytes(b[:8] + len(h).to_bytes(8, "little") + h + b[16 + n:])
        elif how in HEADER_EDITS:
            hdr = json.loads(b[16:16 + n])
            HEADER_EDITS[how](hdr)
            h = json.dumps(hdr).encode()
            tel.write_bytes(b[:8] + len(h).to_bytes(8, "little") + h + b[16 + n:])
        elif how == "directory":
            tel.unlink()
            tel.mkdir()
        elif how == "fifo":
            tel.unlink()
            os.mkfifo(tel)
        elif how == "unreadable":
            os.chmod(tel, 0)
        elif how == "config-json":
            (rec / "config.json").write_text("{not json")
        elif how == "events-broken":
            with open(rec / "events.jsonl", "a") as f:
                f.write('{"t": 1, "kind": "comm')
        else:
            raise ValueError(how)
    return setup


# --- the cases --------------------------------------------------------------------------------
def config_value_cases() -> list[Case]:
    """Every numeric field of the config schema, with values no rig can have."""
    from pneuctl.config import config_model

    cases = []
    for path, base in _numeric_fields(config_model()):
        section = path.split(".")[0]
        cfg = {"sil": SIL, "can": CAN_SIL, "daqmx": RIG}.get(section, SIL)
        for klass, value in (("NaN/inf", ".nan"), ("NaN/inf", ".inf"), ("huge", "1.0e+300"),
                             ("negative huge", "-1.0e+300"), ("unit as text", "'5 bar'")):
            text = _nested(path, value)
            if base == "list":  # a list-valued numeric field: the element is the bad one
                text = _nested(path, f"[{value}, {value}]")
            cases.append(Case("config values", klass, f"{path} = {value}", overlay(cfg, text), timeout=60))
    return cases


def _nested(path: str, value: str) -> str:
    parts = path.split(".")
    text = ""
    for i, p in enumerate(parts):
        text += "  " * i + p + ":" + ("\n" if i < len(parts) - 1 else f" {value}\n")
    return text


def _numeric_fields(model, prefix: str = "") -> list[tuple[str, str]]:
    """(dotted path, "scalar" | "list") of every numeric leaf of a pydantic model; lists of
    models (fault lists) are left to the scenario cases."""
    import types
    import typing

    import pydantic

    def members(ann) -> list:
        if typing.get_origin(ann) in (typing.Union, types.UnionType):
            return [a for a in typing.get_args(ann) if a is not type(None)]
        if typing.get_origin(ann) is typing.Annotated:
            return members(typing.get_args(ann)[0])
        return [ann]

    out = []
    for name, f in model.model_fields.items():
        args = members(f.annotation)
        sub = [a for a in args if isinstance(a, type) and issubclass(a, pydantic.BaseModel)]
        if sub:
            out += _numeric_fields(sub[0], f"{prefix}{name}.")
            continue
        seqs = [a for a in args if typing.get_origin(a) in (list, tuple)]
        if seqs:
            inner = [t for a in seqs for t in typing.get_args(a)]
            if inner and all(t in (int, float, Ellipsis) for t in inner) and float in inner:
                out.append((prefix + name, "list"))
            continue
        if any(a in (int, float) for a in args) and bool not in args and str not in args:
            out.append((prefix + name, "scalar"))
    return out


def safety_cases() -> list[Case]:
    """Values that are numbers in range for their type but switch a safety check off."""
    sil = lambda text: overlay(SIL, text)  # noqa: E731
    return [
        Case("config limits", "disables a check", "stroke_margin 1.0 on a 50 mm stroke",
             sil("watchdog: {stroke_margin: 1.0}")),
        Case("config limits", "disables a check", "late_max 1e9", sil("watchdog: {late_max: 1.0e+9}")),
        Case("config limits", "disables a check", "clear_cycles 1e12", sil("watchdog: {clear_cycles: 1000000000000}")),
        Case("config limits", "disables a check", "transient_cycles 1e9",
             sil("watchdog: {transient_cycles: 1000000000}")),
        Case("config limits", "disables a check", "transient_max 1e9", sil("watchdog: {transient_max: 1000000000}")),
        Case("config limits", "disables a check", "late_cycles 1e12", sil("watchdog: {late_cycles: 1000000000000}")),
        Case("config limits", "gain", "torque_pid kp 1e9", sil("controller: {torque_pid: {kp: 1.0e+9}}")),
        Case("config limits", "gain", "contact_threshold above tau_max",
             sil("supervisor: {contact_threshold: 5.0}")),
        Case("config limits", "cross-check", "daqmx valve range [0, 4] excludes the safe 5 V",
             overlay(RIG, "daqmx: {valves: {range: [0.0, 4.0]}}")),
        Case("config limits", "cross-check", "daqmx pressure sensor 0-5 bar below a 7 bar supply",
             overlay(RIG, "daqmx: {pressure: {sensor: {pressure: [0.0, 5.0e+5]}}}")),
        Case("config limits", "cross-check", "sil pressure sensor 0-5 bar below a 7 bar supply",
             overlay(SIL, "sil: {sensors: {pressure_max: 5.0e+5}}")),
        Case("config limits", "type", "operator.max_clients 0", sil("operator: {max_clients: 0}")),
        Case("config limits", "good", "the shipped sil.yaml", ["check-config", str(SIL)], expect="accept"),
        Case("config limits", "good", "the shipped can-sil.yaml", ["check-config", str(CAN_SIL)], expect="accept"),
        Case("config limits", "good", "the shipped rig-sim.yaml", ["check-config", str(RIG_SIM)], expect="accept"),
    ]


def dbc_cases() -> list[Case]:
    def can(dbc: str | Callable[[Path], str], setup=None, klass="file", name="", expect="refuse"):
        def argv(work: Path) -> list[str]:
            path = dbc(work) if callable(dbc) else dbc
            p = work / "c.yaml"
            p.write_text(f"extends: {CAN_SIL}\ncan: {{dbc: '{path}'}}\n")
            return ["check-config", str(p)]
        return Case("DBC files", klass, name or str(dbc), argv, setup=setup, expect=expect, timeout=30)

    def dbc_text(edit: Callable[[str], str]) -> Callable[[Path], str]:
        def make(work: Path) -> str:
            t = (CONFIG / "can" / "pneuctl.dbc").read_text()
            (work / "x.dbc").write_text(edit(t))
            return str(work / "x.dbc")
        return make

    def sparse(work: Path) -> str:
        p = work / "big.dbc"
        with open(p, "wb") as f:
            f.truncate(60 << 20)
        return str(p)

    def echoes(work: Path, res: dict) -> str | None:
        return "echoed the file's content" if "root:" in res["stderr"] + res["stdout"] else None

    cases = [
        can("/etc/passwd", klass="secret file", name="/etc/passwd"),
        can("/dev/zero", klass="special file", name="/dev/zero"),
        can(lambda w: str(w / "fifo.dbc"), setup=mkfifo("fifo.dbc"), klass="special file", name="a FIFO"),
        can(lambda w: str(w), klass="special file", name="a directory"),
        can(sparse, klass="huge", name="60 MB"),
        can(lambda w: str(w / "missing.dbc"), klass="missing", name="missing file"),
        can(dbc_text(lambda t: ""), klass="empty", name="empty DBC"),
        can(dbc_text(lambda t: t[: len(t) // 2]), klass="truncated", name="half a DBC"),
        can(dbc_text(lambda t: t.replace("(0.", "(0", 1) if "(0." in t else t.replace("(1,", "(0,", 1)),
            klass="factor 0", name="a signal's factor 0"),
        can(dbc_text(lambda t: "\x00\x07\x1b" + t), klass="control bytes", name="control bytes"),
    ]
    cases[0].check = echoes
    return cases


def file_cases() -> list[Case]:
    def special(make: Callable[[Path], str], name: str, klass="special file") -> Case:
        return Case("config files", klass, name, lambda w: ["check-config", make(w)])

    def fifo(w: Path) -> str:
        os.mkfifo(w / "f.yaml")
        return str(w / "f.yaml")

    def loop(w: Path) -> str:
        os.symlink(w / "b.yaml", w / "a.yaml")
        os.symlink(w / "a.yaml", w / "b.yaml")
        return str(w / "a.yaml")

    def unreadable(w: Path) -> str:
        p = w / "u.yaml"
        p.write_text(f"extends: {SIL}\n")
        os.chmod(p, 0)
        return str(p)

    def dev_zero(w: Path) -> str:
        os.symlink("/dev/zero", w / "z.yaml")
        return str(w / "z.yaml")

    def extends_secret(w: Path) -> str:
        p = w / "c.yaml"
        p.write_text("extends: /etc/passwd\n")
        return str(p)

    good = SIL.read_text().replace("extends: joint.yaml", f"extends: {CONFIG / 'joint.yaml'}")
    return [
        special(fifo, "a FIFO named .yaml"),
        special(loop, "a symlink loop"),
        *([special(unreadable, "no read permission", "permissions")] if os.geteuid() != 0 else []),
        special(dev_zero, "/dev/zero behind a .yaml name"),
        special(lambda w: str(w), "a directory"),
        special(extends_secret, "extends: /etc/passwd", "secret file"),
        Case("config files", "control bytes", "NUL", raw_file(good.encode() + b"\nname: a\x00b\n")),
        Case("config files", "control bytes", "BEL", raw_file(good.encode() + b"\nname: a\x07b\n")),
        Case("config files", "control bytes", "ESC", raw_file(good.encode() + b"\nname: a\x1b[31mb\n")),
        Case("config files", "encoding", "latin-1 bytes", raw_file(good.encode() + b"\nname: caf\xe9\n")),
        Case("config files", "binary", "random bytes", raw_file(os.urandom(4096))),
        Case("config files", "empty", "empty file", raw_file(b"")),
        Case("config files", "empty", "only a comment", raw_file(b"# nothing\n")),
        Case("config files", "huge", "300 KB file", raw_file(good.encode() + b"\n#" + b"x" * 300_000 + b"\n")),
        Case("config files", "structure", "a list at top level", raw_file(b"- 1\n- 2\n")),
        Case("config files", "structure", "a scalar at top level", raw_file(b"42\n")),
        Case("config files", "structure", "billion laughs",
             raw_file(b"a: &a [1,1,1,1,1,1,1,1,1]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\n"
                      b"c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]\nd: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]\n"
                      b"e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]\nf: [*e,*e,*e,*e,*e,*e,*e,*e,*e]\n")),
        Case("config files", "structure", "deep nesting", raw_file(b"a: " + b"[" * 200 + b"]" * 200 + b"\n")),
        Case("config files", "structure", "duplicate key", raw_file(good.encode() + b"\nname: x\nname: y\n")),
        Case("config files", "name", "a .txt config", raw_file(good.encode(), "c.txt")),
    ]


def scenario_cases() -> list[Case]:
    base = "duration: 1.0\nseed: 1\n"
    return [
        Case("scenarios", "aliasing", "torque frequency 1000 Hz",
             scenario(base + "torque: {offset: 0.1, amplitude: 0.1, frequency: 1000}\n")),
        Case("scenarios", "NaN/inf", "duration nan", scenario("duration: .nan\n")),
        Case("scenarios", "NaN/inf", "duration inf", scenario("duration: .inf\n")),
        Case("scenarios", "negative", "duration -1", scenario("duration: -1\n")),
        Case("scenarios", "huge", "duration 1e9", scenario("duration: 1.0e+9\n")),
        Case("scenarios", "negative", "seed -1", scenario("duration: 1\nseed: -1\n")),
        Case("scenarios", "commands", "a too-fast set trajectory in commands",
             scenario(base + "commands:\n  - {at: 0.1, command: 'set trajectory --to 1.0 --duration 0.01'}\n")),
        Case("scenarios", "commands", "set torque --step beyond tau_max in commands",
             scenario(base + "commands:\n  - {at: 0.1, command: 'set torque 5.0 --step'}\n")),
        Case("scenarios", "commands", "an unknown command",
             scenario(base + "commands:\n  - {at: 0.1, command: 'launch'}\n")),
        Case("scenarios", "commands", "a command after the end",
             scenario(base + "commands:\n  - {at: 5.0, command: reset}\n")),
        Case("scenarios", "commands", "a command at nan",
             scenario(base + "commands:\n  - {at: .nan, command: reset}\n")),
        Case("scenarios", "faults", "a fault on an unknown channel",
             scenario(base + "faults:\n  - {at: 0.1, kind: drop, channel: p99, duration: 0.1}\n")),
        Case("scenarios", "faults", "a fault of negative duration",
             scenario(base + "faults:\n  - {at: 0.1, kind: drop, channel: p11, duration: -1}\n")),
        Case("scenarios", "trajectory", "a move beyond the soft limits",
             scenario(base + "trajectory:\n  start: 0.0\n  segments:\n    - {move_to: 3.0, duration: 0.5}\n")),
        Case("scenarios", "trajectory", "a move faster than max_speed",
             scenario(base + "trajectory:\n  start: 0.0\n  segments:\n    - {move_to: 0.5, duration: 0.01}\n")),
        Case("scenarios", "trajectory", "a segment of zero duration",
             scenario(base + "trajectory:\n  start: 0.0\n  segments:\n    - {move_to: 0.1, duration: 0}\n")),
        Case("scenarios", "config", "config: names a missing file",
             lambda w: (w.joinpath("s.yaml").write_text("name: bad\nconfig: nowhere.yaml\nduration: 1\n"),
                        ["check-config", str(w / "s.yaml")])[1]),
        Case("scenarios", "run result", "sim of an encoder drop exits 3",
             scenario_sim(base + "faults:\n  - {at: 0.1, kind: drop, channel: x1, duration: 0.5}\n"),
             expect="fault", timeout=120),
        Case("scenarios", "run result", "sim of a refused command fails",
             scenario_sim(base + "commands:\n  - {at: 0.1, command: 'set torque 5.0 --step'}\n"), timeout=120),
    ]


def cli_cases() -> list[Case]:
    def sim(*extra: str) -> Callable[[Path], list[str]]:
        return lambda w: ["sim", str(TORQUE_STEP), "--out", str(w / "out"), *extra]

    cases = []
    for v in ("nan", "inf", "-1", "0", "abc", "1e300", ""):
        cases.append(Case("CLI arguments", "durations", f"sim --duration {v!r}", sim("--duration", v),
                          check=nothing_in("out")))
        cases.append(Case("CLI arguments", "durations", f"demo --duration {v!r}",
                          lambda w, v=v: ["demo", "--duration", v, "--out", str(w / "out")]))
        cases.append(Case("CLI arguments", "durations", f"doctor --seconds {v!r}",
                          ["doctor", "--config", str(SIL), "--seconds", v]))
        cases.append(Case("CLI arguments", "durations", f"run --duration {v!r}",
                          ["run", "--config", str(SIL), "--duration", v]))
    for v in ("-1", "abc", "1e30", "nan"):
        cases.append(Case("CLI arguments", "seed", f"sim --seed {v}", sim("--seed", v), check=nothing_in("out")))
    cases += [
        Case("CLI arguments", "empty path", "run --record ''", ["run", "--config", str(SIL), "--duration", "0.1",
                                                               "--record", ""]),
        Case("CLI arguments", "empty path", "sim --out ''", ["sim", str(TORQUE_STEP), "--out", "", "--duration",
                                                            "0.05"], check=cwd_untouched),
        Case("CLI arguments", "empty path", "sim --out '  '", ["sim", str(TORQUE_STEP), "--out", "  ", "--duration",
                                                              "0.05"], check=cwd_untouched),
        Case("CLI arguments", "empty path", "check-config ''", ["check-config", ""]),
        Case("CLI arguments", "special path", "sim --out /proc/x",
             ["sim", str(TORQUE_STEP), "--out", "/proc/pneuctl-x", "--duration", "0.05"]),
        Case("CLI arguments", "special path", "run --record /proc/x",
             ["run", "--config", str(SIL), "--duration", "0.1", "--record", "/proc/pneuctl-x"], timeout=120),
        Case("CLI arguments", "special path", "sim --out a file", lambda w: (w.joinpath("f").write_text("x"), [
            "sim", str(TORQUE_STEP), "--out", str(w / "f"), "--duration", "0.05"])[1]),
        Case("CLI arguments", "missing file", "sim of a missing scenario", ["sim", "nowhere.yaml", "--out", "o"]),
        Case("CLI arguments", "wrong file", "sim of a config (not a scenario)", ["sim", str(SIL), "--out", "o"]),
        Case("CLI arguments", "wrong file", "run --config of a scenario",
             ["run", "--config", str(TORQUE_STEP), "--duration", "0.1"]),
        Case("CLI arguments", "no loop", "set torque without a loop",
             lambda w: ["set", "torque", "0.1", "--socket", str(w / "none.sock")]),
        Case("CLI arguments", "no loop", "estop without a loop",
             lambda w: ["estop", "--socket", str(w / "none.sock")]),
        Case("CLI arguments", "no loop", "status on a regular file",
             lambda w: (w.joinpath("f.sock").write_text("x"), ["status", "--socket", str(w / "f.sock")])[1]),
    ]
    return cases


def recording_cases() -> list[Case]:
    cases = []
    for how in ("truncated-row", "header-cut", "zero-size", "magic", "header-not-object", *HEADER_EDITS,
                "directory", "fifo",
                *(("unreadable",) if os.geteuid() != 0 else ())):
        for cmd in ("plot", "export"):
            expect = "accept" if how == "truncated-row" else "refuse"
            def argv(w, cmd=cmd):
                return ([cmd, str(w / "rec")] + (["--csv", str(w / "o.csv")] if cmd == "export" else []))
            cases.append(Case("recordings", "damaged", f"{cmd} of a recording with {how}", argv,
                              setup=damage(how), expect=expect, timeout=60))
    for how in ("config-json", "events-broken"):
        cases.append(Case("recordings", "damaged", f"export of a recording with {how}",
                          lambda w: ["export", str(w / "rec"), "--csv", str(w / "o.csv")],
                          setup=damage(how), expect="accept", timeout=60))
    rec = lambda w: recording(w) and None  # noqa: E731
    cases += [
        Case("exports", "overwrite input", "export --csv R/telemetry",
             lambda w: ["export", str(w / "rec"), "--csv", str(w / "rec" / "telemetry")], setup=rec,
             check=intact(), timeout=60),
        Case("exports", "overwrite input", "export --mat R/events.jsonl",
             lambda w: ["export", str(w / "rec"), "--mat", str(w / "rec" / "events.jsonl")], setup=rec,
             check=intact(), timeout=60),
        Case("exports", "overwrite input", "export --csv R/config.json",
             lambda w: ["export", str(w / "rec"), "--csv", str(w / "rec" / "config.json")], setup=rec,
             check=intact(), timeout=60),
        Case("exports", "overwrite input", "export --csv through a symlink to the telemetry",
             lambda w: (os.symlink(w / "rec" / "telemetry", w / "link.csv"),
                        ["export", str(w / "rec"), "--csv", str(w / "link.csv")])[1], setup=rec,
             check=intact(), timeout=60),
        Case("exports", "two outputs", "export --csv X --mat X",
             lambda w: ["export", str(w / "rec"), "--csv", str(w / "x"), "--mat", str(w / "x")], setup=rec,
             timeout=60),
        Case("exports", "empty path", "export --csv ''", lambda w: ["export", str(w / "rec"), "--csv", ""],
             setup=rec, timeout=60),
        Case("exports", "special path", "export --csv /proc/x",
             lambda w: ["export", str(w / "rec"), "--csv", "/proc/pneuctl-x.csv"], setup=rec, timeout=60),
        Case("exports", "special path", "export --csv a directory",
             lambda w: ["export", str(w / "rec"), "--csv", str(w)], setup=rec, timeout=60),
        Case("exports", "good", "export --csv and --mat to two new files",
             lambda w: ["export", str(w / "rec"), "--csv", str(w / "a.csv"), "--mat", str(w / "a.mat")],
             setup=rec, expect="accept", timeout=60),
    ]
    return cases


# --- the operator surface: against a running loop -----------------------------------------------
class LiveLoop:
    """`pneuctl run` (sil, real time) on a private socket, for the operator cases."""

    def __init__(self, tmp: Path):
        self.dir = tmp / "loop"
        self.dir.mkdir()
        os.chmod(self.dir, 0o700)
        self.sock = self.dir / "op.sock"
        cfg = self.dir / "loop.yaml"
        cfg.write_text(f"extends: {SIL}\nname: bad-inputs\noperator: {{socket: {self.sock}}}\n"
                       "watchdog: {on_fault: hold}\n")
        exe = Path(sys.executable).parent / "pneuctl"
        self.proc = subprocess.Popen([str(exe), "run", "--config", str(cfg), "--duration", "3600",
                                      "--record", str(self.dir / "rec")],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the loop did not start: {self.proc.stderr.read().decode()[-400:]}")
            try:
                if self.request({"command": "status"}).get("ok"):
                    return
            except OSError:
                pass
            time.sleep(0.5)
        raise RuntimeError("the loop's socket did not answer in 240 s")

    def request(self, msg: dict | bytes, timeout: float = 10.0) -> dict:
        s = socket.socket(socket.AF_UNIX)
        s.settimeout(timeout)
        try:
            s.connect(str(self.sock))
            s.sendall(msg if isinstance(msg, bytes) else json.dumps(msg).encode() + b"\n")
            buf = b""
            while b"\n" not in buf:
                b = s.recv(1 << 16)
                if not b:
                    break
                buf += b
            return json.loads(buf.split(b"\n")[0] or b"{}")
        finally:
            s.close()

    def status(self) -> dict:
        return self.request({"command": "status"})["status"]

    def close(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(timeout=60)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(self.proc.pid, signal.SIGKILL)


def operator_cases(lp: LiveLoop) -> list[Case]:
    sock = str(lp.sock)
    cases = []
    bad_values = {"NaN/inf": ["nan", "inf", "-inf"], "huge": ["1e300", "-1e300"], "type": ["abc", "0x10", "1,5"],
                  "unit as text": ["0.3Nm", "5bar"], "empty": [""]}
    for klass, values in bad_values.items():
        for v in values:
            cases.append(Case("operator commands", klass, f"set torque {v!r}", ["set", "torque", v, "--socket", sock]))
            cases.append(Case("operator commands", klass, f"set impedance --stiffness {v!r}",
                              ["set", "impedance", "--stiffness", v, "--socket", sock]))
            cases.append(Case("operator commands", klass, f"set trajectory --to {v!r}",
                              ["set", "trajectory", "--to", v, "--duration", "1", "--socket", sock]))
            cases.append(Case("operator commands", klass, f"set position {v!r}",
                              ["set", "position", v, "--socket", sock]))
    cases += [
        Case("operator commands", "limits", "set torque beyond tau_max", ["set", "torque", "5", "--socket", sock]),
        Case("operator commands", "limits", "set torque sine at 1000 Hz",
             ["set", "torque", "0.1", "--sine", "0.1,1000", "--socket", sock]),
        Case("operator commands", "limits", "set trajectory too fast",
             ["set", "trajectory", "--to", "1.0", "--duration", "0.01", "--socket", sock]),
        Case("operator commands", "limits", "set position beyond the soft limit",
             ["set", "position", "3.0", "--socket", sock]),
        Case("operator commands", "limits", "set impedance negative damping",
             ["set", "impedance", "--damping-ratio", "-1", "--socket", sock]),
        Case("operator commands", "unknown", "set nothing", ["set", "nothing", "1", "--socket", sock]),
        Case("operator commands", "unknown", "mode warp", ["mode", "warp", "--socket", sock]),
    ]
    return cases


def raw_socket_cases(lp: LiveLoop) -> list[tuple[str, str, bytes]]:
    return [
        ("raw socket", "binary", os.urandom(512) + b"\n"),
        ("raw socket", "NUL bytes", b'{"id": 1, "command": "sta\x00tus"}\n'),
        ("raw socket", "not JSON", b"status please\n"),
        ("raw socket", "JSON of the wrong type", b"[1, 2, 3]\n"),
        ("raw socket", "JSON of the wrong type", b'{"command": 42}\n'),
        ("raw socket", "JSON of the wrong type", b'{"command": null}\n'),
        ("raw socket", "huge id", json.dumps({"id": "x" * 3000, "command": "status"}).encode() + b"\n"),
        ("raw socket", "deep nesting", b'{"id": ' + b"[" * 1000 + b"]" * 1000 + b', "command": "status"}\n'),
        ("raw socket", "huge line", b"x" * (1 << 20) + b"\n"),
        ("raw socket", "half a line, then close", b'{"command": "set tor'),
        ("raw socket", "NaN in JSON", b'{"id": NaN, "command": "status"}\n'),
        ("raw socket", "unicode", '{"command": "set torque \u0661"}\n'.encode()),
    ]


def run_operator(tmp: Path, failures: list[Outcome]) -> list[Outcome]:
    out: list[Outcome] = []
    try:
        lp = LiveLoop(tmp)
    except RuntimeError as e:
        print(f"operator surface skipped: {e}", file=sys.stderr)
        return out
    try:
        before = lp.status()
        for c in operator_cases(lp):
            out.append(run_case(c, tmp))
        for surface, klass, payload in raw_socket_cases(lp):
            case = Case(surface, klass, klass, [])
            try:
                s = socket.socket(socket.AF_UNIX)
                s.settimeout(10)
                s.connect(str(lp.sock))
                try:
                    s.sendall(payload)
                except BrokenPipeError:  # refused mid-line (too long): the reply may still be there
                    pass
                if not payload.endswith(b"\n"):
                    s.close()
                    out.append(Outcome(case, "clean", "closed mid-line"))
                    continue
                buf = b""
                try:
                    while b"\n" not in buf:
                        b = s.recv(1 << 16)
                        if not b:
                            break
                        buf += b
                except (ConnectionResetError, BrokenPipeError):
                    pass
                s.close()
                line = buf.split(b"\n")[0]
                try:
                    reply = json.loads(line) if line else None
                except json.JSONDecodeError:
                    reply = None
                if reply is None:
                    out.append(Outcome(case, "unclear", f"no one-line reply (got {line[:80]!r})"))
                elif reply.get("ok"):
                    out.append(Outcome(case, "silent", f"answered ok: {line[:80]!r}"))
                else:
                    out.append(Outcome(case, "clean", str(reply.get("error"))[:120]))
            except (OSError, socket.timeout) as e:
                out.append(Outcome(case, "hang" if isinstance(e, socket.timeout) else "unclear", repr(e)))
        # observers that hold every slot and never read: estop must still get through
        observers = []
        try:
            for _ in range(int(before.get("operator", {}).get("max_clients", 8)) + 2):
                s = socket.socket(socket.AF_UNIX)
                s.connect(str(lp.sock))
                s.sendall(b'{"command": "status"}\n' * 20)
                observers.append(s)
            time.sleep(0.5)
            c = Case("operator commands", "full socket", "estop with every slot held by slow observers",
                     ["estop", "--socket", str(lp.sock)], expect="accept")
            out.append(run_case(c, tmp))
        finally:
            for s in observers:
                s.close()
        after = lp.status()
        out.append(_loop_undisturbed(before, after))
    finally:
        lp.close()
    return out


def _loop_undisturbed(before: dict, after: dict) -> Outcome:
    case = Case("operator commands", "loop undisturbed", "the loop never faulted on bad input", [])
    fault = after.get("fault") or {}
    cause = fault.get("cause") if isinstance(fault, dict) else fault
    if cause and "estop" not in str(cause):
        return Outcome(case, "silent", f"the loop faulted: {str(cause)[:120]}")
    return Outcome(case, "clean", f"state {after.get('state')}, cause {cause}")


# --- main ---------------------------------------------------------------------------------------
SURFACES = {
    "files": file_cases, "dbc": dbc_cases, "limits": safety_cases, "scenarios": scenario_cases,
    "cli": cli_cases, "recordings": recording_cases, "values": config_value_cases,
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--surface", action="append", choices=[*SURFACES, "operator"],
                    help="only these surfaces (default: all)")
    ap.add_argument("--failures", action="store_true", help="list every case that was not clean")
    ap.add_argument("--json", type=Path, help="also write every outcome to this file")
    args = ap.parse_args()
    chosen = args.surface or [*SURFACES, "operator"]
    outcomes: list[Outcome] = []
    with tempfile.TemporaryDirectory(prefix="pneuctl-bad-") as td:
        tmp = Path(td)
        for name in chosen:
            if name == "operator":
                outcomes += run_operator(tmp, outcomes)
                continue
            for c in SURFACES[name]():
                outcomes.append(run_case(c, tmp))
            print(f"{name}: {sum(1 for o in outcomes)} cases so far", file=sys.stderr)
        _restore_permissions(tmp)
    table: dict[tuple[str, str], Counter] = defaultdict(Counter)
    for o in outcomes:
        table[(o.case.surface, o.case.klass)][o.verdict] += 1
    verdicts = ["clean", "silent", "traceback", "hang", "unclear", "harness"]
    print(f"{'surface':<20} {'class':<24} {'tried':>5} " + " ".join(f"{v:>9}" for v in verdicts))
    total: Counter = Counter()
    for (s, k), cnt in sorted(table.items()):
        total.update(cnt)
        print(f"{s:<20} {k:<24} {sum(cnt.values()):>5} " + " ".join(f"{cnt[v]:>9}" for v in verdicts))
    print(f"{'all':<20} {'':<24} {sum(total.values()):>5} " + " ".join(f"{total[v]:>9}" for v in verdicts))
    if args.failures:
        for o in outcomes:
            if o.verdict != "clean":
                print(f"  {o.verdict:<9} {o.case.surface} / {o.case.name}: {o.detail}")
    if args.json:
        args.json.write_text(json.dumps([{"surface": o.case.surface, "class": o.case.klass, "name": o.case.name,
                                          "verdict": o.verdict, "detail": o.detail} for o in outcomes], indent=1))
    return 0 if all(o.verdict == "clean" for o in outcomes) else 1


def _restore_permissions(tmp: Path) -> None:
    for p in tmp.rglob("*"):
        try:
            if not p.is_symlink() and not stat.S_ISFIFO(p.lstat().st_mode):
                os.chmod(p, 0o700)
        except OSError:
            pass


if __name__ == "__main__":
    sys.exit(main())
