"""A lab's own driver from its own package, with no edit of pneuctl: found through the
entry-point group `pneuctl.drivers`, with its own config section and no plant, it runs through
`pneuctl check-config`, `pneuctl doctor` and `pneuctl run` as a lab would run them (each in a
subprocess, the package put on PYTHONPATH with a dist-info that importlib.metadata reads, so
nothing is installed into the venv)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from hal.configfile import load_tree, validate
from hal.contract import ValveCommand
from hal.model.params import PlantConfig
from pneuctl.recording.telemetry import load

REPO = Path(__file__).resolve().parent.parent
TIMEOUT = 120

# The lab's package. Its rig reads a joint at rest (the resting pressures, both pistons centred)
# with one ADC step of dither, as a converter whose noise spans many steps reads a steady
# pressure; it keeps every command it is written and leaves them in a file when closed.
LABRIG = '''
"""labrig: the driver of a rig pneuctl has never heard of."""

import json
import os
import time
from pathlib import Path

from pydantic import Field

from hal.contract import Capabilities, ConfigCheck, DoctorCheck, Driver, SensorNoise, SensorSample
from hal.model.params import Strict
from hal.registry import DriverSpec


class LabRigConfig(Strict):
    bore: float = Field(2.0e5, gt=0, description="what the bore sides read, Pa abs")
    rod: float = Field(3.0e5, gt=0, description="what the rod sides read, Pa abs")
    adc_step: float = Field(10.0, gt=0, description="Pa per ADC step")
    noise: float = Field(500.0, ge=0, description="noise std, Pa")
    log: str = Field(description="file the commands go to when the driver is closed")


class LabRigDriver(Driver):
    name = "labrig"

    def __init__(self, section, period):
        super().__init__()
        self.section = section
        self.sample = SensorSample()
        self.commands = []
        self._index = 0

    @classmethod
    def from_config(cls, config):
        return cls(config.labrig, config.loop.period)

    @classmethod
    def check_config(cls, section, period):
        out = ConfigCheck(summary=[f"labrig      a resting joint at {section.bore / 1e5:g} / {section.rod / 1e5:g} "
                                   f"bar, {1 / period:.0f} Hz"])
        if section.rod <= section.bore:
            out.errors.append(("rod", f"must be above bore = {section.bore:g} Pa (got {section.rod:g})"))
        return out

    @classmethod
    def sensor_noise(cls, section):
        return SensorNoise(section.adc_step, section.noise, 1.0e-6, 0.0)

    @classmethod
    def doctor(cls, config):
        where = Path(config.labrig.log).parent
        ok = os.access(where, os.W_OK)
        return [DoctorCheck("PASS" if ok else "FAIL", "labrig", f"log directory {where} "
                            + ("writable" if ok else "not writable"), "" if ok else "make it writable")]

    @property
    def capabilities(self):
        return Capabilities(paces_loop=False, timebase="host")

    def read(self, cycle):
        s = self.sample
        self._index += 1
        q = self.section.adc_step * (self._index & 1)
        s.index = self._index
        s.t_ns = s.host_ns = time.monotonic_ns()
        s.p11 = s.p21 = self.section.bore + q
        s.p12 = s.p22 = self.section.rod + q
        s.x1 = s.x2 = 0.0
        return s

    def write(self, cmd, cycle):
        self.commands.append((cmd.u1, cmd.u2))

    def _on_close(self):
        Path(self.section.log).write_text(json.dumps(self.commands))


SPEC = DriverSpec("labrig", "labrig:LabRigDriver", section="labrig", config_model="labrig:LabRigConfig",
                  description="a lab's own rig (a test's throw-away package)")
'''


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """(environment with the lab's package on PYTHONPATH, config file, command log, directory)."""
    d = tmp_path_factory.mktemp("lab")
    site = d / "site"
    site.mkdir()
    (site / "labrig.py").write_text(LABRIG)
    info = site / "labrig-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: labrig\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[pneuctl.drivers]\nlabrig = labrig:SPEC\n")
    log = d / "commands.json"
    cfg = d / "lab.yaml"
    cfg.write_text(textwrap.dedent(f"""\
        extends: {REPO / 'config' / 'joint.yaml'}
        name: labrig-test
        driver: labrig
        labrig: {{log: {log}}}
        # a good neighbour on a shared test machine: the plug-in is under test, not the host
        loop: {{realtime: {{priority: 0, lock_memory: false, cpu_dma_latency: null}}}}
        watchdog: {{late_after: 0.01, late_cycles: 2500, late_max: 1.0}}
        operator: {{socket: {d / 'op.sock'}}}
        """))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")]))}
    return env, cfg, log, d


def pneuctl(env: dict, *args: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pneuctl.cli", *map(str, args)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT)


def test_the_plug_in_is_not_installed_here(lab):
    from hal import registry

    assert "labrig" not in registry.available()  # only the subprocesses see it: nothing was installed


def test_check_config_with_the_labs_driver(lab):
    env, cfg, _, d = lab
    r = pneuctl(env, "check-config", cfg)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "ok" and "  driver      labrig" in lines
    assert "  labrig      a resting joint at 2 / 3 bar, 2500 Hz" in lines
    # the watchdog assumes the sensors the driver declares
    assert any("pressure_stuck" in ln and "(ADC step 10 Pa, noise 500 Pa)" in ln for ln in lines), lines
    assert not any(ln.strip().startswith(("sil ", "stability")) for ln in lines)  # no plant simulated here
    bad = d / "bad.yaml"
    bad.write_text(f"extends: {cfg}\nlabrig: {{rod: 1.0e+5}}\n")
    r = pneuctl(env, "check-config", bad)
    assert r.returncode == 2
    assert r.stderr.strip() == f"{bad}: labrig.rod: must be above bore = 200000 Pa (got 100000)"


def test_doctor_with_the_labs_driver(lab):
    env, cfg, log, _ = lab
    r = pneuctl(env, "doctor", "--config", cfg, "--seconds", "0.2")
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    assert f"PASS  labrig      log directory {log.parent} writable" in lines
    assert not any(" driver " in ln for ln in lines)  # the driver declared its checks: no generic line


def test_run_with_the_labs_driver(lab):
    env, cfg, log, d = lab
    rec = d / "run"
    r = pneuctl(env, "run", "--config", cfg, "--duration", "1", "--record", rec)
    summary = json.loads((rec / "summary.json").read_text())
    late_only = summary["faults"] and all("late" in cause for _, cause in summary["faults"])
    assert r.returncode == 0 or (r.returncode == 3 and late_only), (r.returncode, r.stdout, r.stderr)
    tel = load(rec).cycles()
    n = len(tel["t"])
    assert n == summary["cycles"] > 100
    # what the driver was written: the safe command at activation, then each cycle's command as
    # recorded, then the safe command on the exit path
    safe = validate(PlantConfig, load_tree(REPO / "config" / "joint.yaml"), "plant").valve.safe_command
    written = json.loads(log.read_text())
    assert tuple(written[0]) == safe == (ValveCommand().u1, ValveCommand().u2)
    np.testing.assert_array_equal(np.array(written[1:1 + n]), np.column_stack([tel["u1"], tel["u2"]]))
    assert written[1 + n:] and all(tuple(c) == safe for c in written[1 + n:])
    assert not np.any(tel["fault"]) or late_only  # the resting joint passes every check of the watchdog
