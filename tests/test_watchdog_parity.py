"""The compiled watchdog against the frozen pre-change one (tests/reference/watchdog_pre), on
recorded call streams: every result (cause texts included), and after every call every state
the loop, the commands and the detector statistics read (latch, current cause, reset, counts,
the detectors' peaks, the spool model, the direction windows), compared exactly.

Streams: lockstep SIL runs with every fault kind of the SIL injector (drop, freeze, spike,
nan, stale, timeout, driver_error, transient_error, stall) and resets, runs whose faults only
the plausibility checks see (a frozen encoder or pressure, small spikes), and a clean
contact-loss run replayed open-loop with what no lockstep run produces: a mirrored or dead
channel, encoder offsets, late cycles, estops and resets at chosen cycles.
"""

from __future__ import annotations

import random
import subprocess
import sys

import pytest

from pneuctl.runtime import watchdog as wd_module
from pneuctl.runtime.watchdog import Watchdog
from tests.reference import watchdog_calls as wc
from tests.reference.watchdog_pre.watchdog import Watchdog as FrozenWatchdog

KINDS = ["drop", "freeze", "spike", "nan", "stale", "timeout", "driver_error", "transient_error", "stall"]
CHANNELS = ["p11", "p12", "p21", "p22", "x1", "x2"]
SPIKE = {"p11": 9e5, "p12": -3e5, "p21": 4e5, "p22": 8e5, "x1": 0.004, "x2": -0.03}
SMALL_SPIKE = {"p11": 3e4, "p12": -3e4, "p21": 3e4, "p22": -3e4, "x1": 2e-5, "x2": -5e-3}


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN (a NaN sample's value is part of a cause's state)."""
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return bool(a == b)


# in wc.state: the detectors' peaks and the direction windows' model sums, the two values the
# watchdogs compute through the compiled model call (certain_rates)
_MODEL_SUMS = (10, 12)


def _close(a: tuple, b: tuple, rel: float = 1e-12, abs_pa: float = 1e-9) -> bool:
    """Equal to 1e-12 relative or 1e-9 Pa (the sums are pressure changes in Pa, compared with
    a threshold of kPa; a window's sum can cancel to near 0 while its terms carry the ulps of
    values ~1e3 Pa). The direction windows' model sums (and the peaks made of
    them) come out a few ulp apart between a process that compiled the watchdog's numba code
    and one that loaded it from the cache, in the frozen reference and in the compiled
    watchdog alike (measured on fault-reset: every result and every other state identical,
    the sums not; telemetry identical, scripts/scenario_digests.py); on a fresh machine the
    two watchdogs of this test need not be in the same one of those states. Not a difference
    of either watchdog's logic: a decision would differ by far more. Everything else compares
    exactly."""
    return len(a) == len(b) and all(x == y or abs(x - y) <= abs_pa + rel * max(abs(x), abs(y))
                                    for x, y in zip(a, b))


def _same_call(a: tuple, b: tuple) -> bool:
    (ra, sa), (rb, sb) = a, b
    if not _same(ra, rb) or len(sa) != len(sb):
        return False
    return all(_close(x, y) if i in _MODEL_SUMS else _same(x, y) for i, (x, y) in enumerate(zip(sa, sb)))


def check_parity(cfg, calls: list) -> list[str]:
    """Replay `calls` on both watchdogs; the causes the stream latched (so a test can say what it covered)."""
    new = wc.replay(calls, Watchdog.from_config(cfg))
    ref = wc.replay(calls, FrozenWatchdog.from_config(cfg))
    assert len(new) == len(ref)
    for i, (a, b) in enumerate(zip(new, ref)):
        assert _same_call(a, b), f"call {i} {calls[i][:1]}: new {a} != frozen {b}"
    return [r for r, _st in ref if isinstance(r, str)]


def _hold_run(faults: list, resets: list[float], duration: float, seed: int = 3) -> dict:
    return {"name": "parity", "config": str(wc.REPO / "config" / "sil.yaml"), "duration": duration, "seed": seed,
            "overrides": {"watchdog": {"on_fault": "hold", "clear_cycles": 10},
                          "supervisor": {"realign_time": 0.05, "hold_time": 0.05},
                          "sil": {"contact": {"enabled": True}}},
            "trajectory": {"start": 0.0, "segments": [{"move_to": -0.8, "duration": 0.2}, {"move_to": 0.3,
                                                                                         "duration": 1.0}]},
            "torque": {"offset": 0.3, "amplitude": 0.1, "frequency": 5.0},
            "faults": faults, "commands": [{"at": t, "command": "reset"} for t in resets]}


@pytest.fixture(scope="session", autouse=True)
def _frozen_from_its_cache():
    """The frozen certain_rates as the pre-change code ran it: loaded from numba's cache. The
    one compiled in this process, the first time, gave results an ulp apart (seen in the
    direction windows' sums): a numba fresh-compile effect of that code, not of either
    watchdog's logic; so a subprocess fills the cache first."""
    subprocess.run([sys.executable, "-c", "from tests.reference.watchdog_pre.watchdog import Watchdog; "
                    "from hal.model.params import PlantConfig, ModelParams; "
                    "from pneuctl.schema.watchdog import WatchdogConfig; "
                    "Watchdog(WatchdogConfig(), ModelParams.from_config(PlantConfig()))"],
                   cwd=wc.REPO, check=True)


@pytest.fixture(scope="session")
def contact_loss():
    return wc.record(wc.scenario_file("contact-loss"))


def test_contact_loss_and_fault_reset_runs(contact_loss):
    cfg, calls = contact_loss
    assert check_parity(cfg, calls) == [] and len(calls) > 70000
    causes = check_parity(*wc.record(wc.scenario_file("fault-reset")))
    assert any(c.startswith("p12 =") for c in causes) and "encoder channel reported invalid" in causes


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_every_injector_fault_kind_with_resets(seed):
    rng = random.Random(seed)
    duration = 2.4
    faults = []
    for kind in KINDS * 3:
        ev = {"at": round(rng.uniform(0.3, duration - 0.1), 4), "kind": kind}
        if kind == "stall":
            ev["duration"] = 0.001
        else:
            ev["duration"] = rng.choice([0.0, 0.0, round(rng.uniform(0.001, 0.05), 4)])
        if kind in ("drop", "freeze", "spike", "nan"):
            ev["channel"] = rng.choice(CHANNELS)
        if kind == "spike":
            ev["value"] = rng.choice([SPIKE, SMALL_SPIKE])[ev["channel"]]
        faults.append(ev)
    resets = sorted(round(rng.uniform(0.3, duration - 0.01), 4) for _ in range(40))
    cfg, calls = wc.record(_hold_run(faults, resets, duration))
    causes = check_parity(cfg, calls)
    assert len(causes) >= 5 and any("is nan" in c for c in causes)


def test_faults_only_the_plausibility_checks_see():
    faults = [{"at": 0.35, "kind": "freeze", "channel": "x1", "duration": 0.1},
              {"at": 0.6, "kind": "spike", "channel": "x2", "value": 2e-5, "duration": 0},
              {"at": 0.8, "kind": "freeze", "channel": "p21", "duration": 0.2},
              {"at": 1.1, "kind": "spike", "channel": "p11", "value": 3e4, "duration": 0},
              {"at": 1.3, "kind": "freeze", "channel": "p12"},
              {"at": 1.3, "kind": "freeze", "channel": "p22"}]
    resets = [0.5, 0.7, 1.05, 1.2, 1.4, 1.5]
    causes = check_parity(*wc.record(_hold_run(faults, resets, 1.6)))
    names = {c.split(":")[0] for c in causes}
    assert {"encoder_consistency", "pressure_stuck"} <= names, causes


def _transform(calls: list, fn) -> list:
    """calls with every sample's values replaced by fn(cycle, values) (a list, or None to keep)."""
    out, k = [], 0
    for c in calls:
        if c[0] == "sample" and c[1] is not None:
            v = list(c[1])
            r = fn(k, v)
            if r is not None:
                c = (c[0], tuple(r)) + c[2:]
            k += 1
        out.append(c)
    return out


@pytest.mark.parametrize("channel", ["p11", "p12", "p21", "p22"])
def test_a_mirrored_pressure(contact_loss, channel):
    """A pressure that moves against the flow (crossed tubes): pressure_direction."""
    cfg, calls = contact_loss
    j = wc.FIELDS.index(channel)
    v0 = {}

    def mirror(k, v):
        if k < 3000:
            return None
        v0.setdefault("v", v[j])
        v[j] = 2.0 * v0["v"] - v[j]
        return v

    assert any(c.startswith("pressure_direction") for c in check_parity(cfg, _transform(calls, mirror)))


def test_dead_channels_offsets_late_cycles_estops_and_resets(contact_loss):
    cfg, calls = contact_loss
    x1, x2 = wc.FIELDS.index("x1"), wc.FIELDS.index("x2")

    def fault(k, v):
        if 2000 <= k < 2100:
            v[x1] = 0.0  # a dead encoder reading 0
        elif 5000 <= k < 5200:
            v[x2] += 3e-4  # an offset: consistency, not range
        elif k == 7000:
            v[x1] += 1e-5
        else:
            return None
        return v

    stream = _transform(calls, fault)
    out, k = [], 0
    for c in stream:
        if c[0] == "sample":
            # late cycles in a row beyond late_cycles (sil.yaml: 250), and one beyond late_max (0.1 s)
            if 11000 <= k < 11300 or k == 13000:
                c = c[:2] + (300_000 if k != 13000 else 200_000_000,) + c[3:]
            if k in (3000, 6000, 12000, 15000, 15001):
                out.append(("estop", "parity" if k != 15001 else ""))
            if k % 250 == 0 or k in (3001, 3050, 6100):
                out.append(("reset",))
            k += 1
        out.append(c)
    causes = check_parity(cfg, out)
    names = {c.split(":")[0].split(" (")[0] for c in causes}
    assert {"estop", "encoder_consistency"} <= names, causes
    assert any("late" in c for c in causes), causes


def test_the_blocks_as_plain_python_judge_as_the_compiled_step(contact_loss):
    """The compiled step's blocks, run as the Python they are written in (pneuctl/control/jit.py
    `block`), on the same record: the same results and state (a stretch of contact-loss with a
    dead encoder and a repeated sample, so plain causes, the detectors and restarts all run)."""
    cfg, calls = contact_loss
    x1 = wc.FIELDS.index("x1")

    def fault(k, v):
        if 1500 <= k < 1510:
            v[x1] = 0.0
            return v
        if k == 1600:
            v[0] -= 1  # the index of the sample before: stale
            return v
        return None

    stream = _transform(calls[:6000], fault)
    py = Watchdog.from_config(cfg)
    py._judge = wd_module.judge_cycle
    a, b = wc.replay(stream, Watchdog.from_config(cfg)), wc.replay(stream, py)
    assert all(_same(x, y) for x, y in zip(a, b))
    assert any(isinstance(r, str) for r, _ in a)
