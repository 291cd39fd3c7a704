"""The command line as a process ends with os._exit once a command has finished (pneuctl.cli._Cli):
the exit codes, the output and every file must be what the normal interpreter exit gives."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pneuctl.recording.events import read_events
from pneuctl.recording.telemetry import load

ROOT = Path(__file__).resolve().parents[1]


def cli(*args: str, normal: bool = False, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("PNEUCTL_NORMAL_EXIT", None)
    if normal:
        env["PNEUCTL_NORMAL_EXIT"] = "1"
    return subprocess.run([sys.executable, "-m", "pneuctl.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


@pytest.mark.parametrize("args,code", [(("check-config", "config/sil.yaml"), 0),
                                       (("check-config", "config/no-such-file.yaml"), 2),
                                       (("sim", "config/scenarios/contact-loss.yaml"), 2)])  # --out missing
def test_exit_codes_and_output_are_those_of_the_normal_exit(args, code):
    prompt, normal = cli(*args), cli(*args, normal=True)
    assert prompt.returncode == normal.returncode == code
    assert prompt.stdout == normal.stdout and prompt.stderr == normal.stderr


def test_a_sim_that_exits_promptly_leaves_every_file_complete(tmp_path):
    out = tmp_path / "run"
    r = cli("sim", "config/scenarios/contact-loss.yaml", "--out", str(out), "--duration", "0.2")
    assert r.returncode == 0, r.stderr
    assert r.stdout.rstrip().splitlines()[-1].startswith("real-time factor:")  # the last line was flushed
    tm = load(out)
    assert tm.state_names[int(tm["state"][-1])] == "STOPPED"  # the exit path's row, the very last one written
    events = read_events(out)
    assert events and events[-1]["reason"] == "duration"  # the last event (the stop) was written
    ref = tmp_path / "ref"
    cli("sim", "config/scenarios/contact-loss.yaml", "--out", str(ref), "--duration", "0.2", normal=True)
    for name in ("telemetry", "events.jsonl", "metrics.json"):
        if (ref / name).exists() or (out / name).exists():
            a, b = (out / name).read_bytes(), (ref / name).read_bytes()
            if name == "telemetry":
                ta, tb = load(out), load(ref)
                assert {k: v.tobytes() for k, v in ta.items() if k not in ("compute_ns", "wake_latency_ns")} == \
                       {k: v.tobytes() for k, v in tb.items() if k not in ("compute_ns", "wake_latency_ns")}
            elif name == "metrics.json":
                assert json.loads(a).keys() == json.loads(b).keys()
            else:
                assert len(a.splitlines()) == len(b.splitlines())
