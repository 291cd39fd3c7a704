"""The watchdog (pneuctl.runtime.watchdog): every cause, latching, reset refused while the cause is
present, clearing after clear_cycles clean cycles; and each fault injected in SIL through a
scenario (lockstep, the same loop core as `pneuctl run`, so the cycle numbers are exact):
safe voltages and FAULT from the cycle of the fault on, latched, a refused reset, a reset
that clears only after clear_cycles clean cycles, then REALIGN -> TRACKING."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hal.contract import SensorSample, SensorStatus, ValveCommand
from hal.model.params import ModelParams, PlantConfig
from hal.sil.driver import SilDriver
from pneuctl.control import force_control as fc
from pneuctl.control.supervisor import State
from pneuctl.experiments.scenario import load_scenario
from pneuctl.experiments.sim import run_scenario
from pneuctl.recording.telemetry import load
from pneuctl.runtime import step as step_module
from pneuctl.runtime.watchdog import Watchdog
from pneuctl.schema.watchdog import WatchdogConfig

REPO = Path(__file__).resolve().parent.parent
SIL_YAML = REPO / "config" / "sil.yaml"
P = ModelParams.from_config(PlantConfig())
MS = 1_000_000  # ns


# --- unit tests on synthetic samples ---------------------------------------------------------


def _noise(seq: int, channel: int) -> float:
    """A healthy sensor's noise, deterministic: never the same reading twice in a row (a
    constant reading is a stuck sensor to the watchdog), within +-500 Pa, no trend."""
    return 100.0 * ((7 * seq + 3 * channel) % 11 - 5)


def good(seq: int, **kw) -> SensorSample:
    s = SensorSample(index=seq, t_ns=seq * 400_000, p11=2.0e5 + _noise(seq, 0), p12=2.4e5 + _noise(seq, 1),
                     p21=2.0e5 + _noise(seq, 2), p22=2.4e5 + _noise(seq, 3), x1=-0.001, x2=0.001)
    for k, v in kw.items():
        setattr(s, k, v)
    return s


OK_CMD = ValveCommand(5.1, 4.9)


def make(**cfg) -> Watchdog:
    return Watchdog(WatchdogConfig(**cfg), P)


def check(wd: Watchdog, s: SensorSample | None, cmd: ValveCommand | None, lateness_ns: int,
          driver_error: str | None) -> str | None:
    """One whole cycle as the loop's step judges it: the sample, then (clean) the command,
    then (clean) the command on the valves."""
    cause = wd.check_sample(s, lateness_ns, driver_error)
    if cause is None and cmd is not None:
        cause = wd.check_command(cmd)
        if cause is None:
            wd.commanded(cmd)
    return cause


class Feed:
    """Feeds a watchdog one cycle at a time with fresh sequence numbers."""

    def __init__(self, wd: Watchdog):
        self.wd = wd
        self.seq = 0

    def clean(self, n: int = 1, lateness_ns: int = 0) -> None:
        for _ in range(n):
            self.seq += 1
            assert check(self.wd, good(self.seq), OK_CMD, lateness_ns, None) is None

    def bad(self, **kw) -> str | None:
        self.seq += 1
        return check(self.wd, good(self.seq, **kw), OK_CMD, 0, None)


def test_clean_samples_never_fault():
    wd = make()
    f = Feed(wd)
    f.clean(100, lateness_ns=int(0.1 * MS))  # a little late, under late_after
    assert wd.fault is None and wd.fault_count == 0 and not wd.new_fault and wd.current is None


SAMPLE_CAUSES = [
    ("timeout", {"status": SensorStatus.TIMEOUT}, "sensor timeout"),
    ("driver_status", {"status": SensorStatus.DRIVER_ERROR}, "driver reported an error"),
    ("pressure_low", {"p12": 0.4e5}, "p12 = 0.400 bar abs outside"),
    ("pressure_high", {"p21": P.P_sup + 0.5e5 + 1.0}, "p21 ="),
    ("pressure_zero_dropped", {"p22": 0.0}, "p22 = 0.000 bar"),
    ("pressure_nan", {"p11": math.nan}, "p11 is nan"),
    ("pressure_inf", {"p11": math.inf}, "p11 is inf"),
    ("pressure_invalid_bit", {"status": SensorStatus.PRESSURE_INVALID}, "pressure channel reported invalid"),
    ("piston_outside", {"x1": -(0.5 * P.L + 1e-4)}, "piston x1"),
    ("piston_nan", {"x2": math.nan}, "x2 is nan"),
    ("encoder_invalid_bit", {"status": SensorStatus.ENCODER_INVALID}, "encoder channel reported invalid"),
]


@pytest.mark.parametrize("name,change,text", SAMPLE_CAUSES, ids=[c[0] for c in SAMPLE_CAUSES])
def test_each_sample_cause_latches_at_once(name, change, text):
    wd = make()
    f = Feed(wd)
    f.clean(5)
    cause = f.bad(**change)
    assert cause is not None and text in cause
    assert wd.fault == cause and wd.new_fault and wd.fault_count == 1 and wd.current == cause
    f.clean(1)
    assert wd.fault == cause  # latched: the cause is gone, the fault is not
    assert not wd.new_fault and wd.current is None


def test_limits_are_inclusive():
    # the pistons jump to the stroke ends in one cycle here, which the encoder plausibility
    # checks refuse (their own tests below): only the stroke limit is under test
    wd = make(stroke_margin=0.001, encoder_rate={"enabled": False}, encoder_consistency={"enabled": False})
    f = Feed(wd)
    f.clean(1)
    assert f.bad(p11=wd.p_hi, p12=wd.p_lo) is None
    assert f.bad(x1=0.5 * P.L + 0.001, x2=-(0.5 * P.L + 0.001)) is None
    assert f.bad(x1=0.5 * P.L + 0.0011) is not None


def test_driver_error_and_non_finite_command():
    wd = make()
    cause = check(wd, good(1), OK_CMD, 0, "bus off")
    assert cause == "driver error: bus off" and wd.fault == cause
    wd2 = make()
    cause = check(wd2, good(1), ValveCommand(math.nan, 5.0), 0, None)
    assert cause.startswith("non-finite valve command") and wd2.fault == cause
    wd3 = make()
    assert check(wd3, good(1), ValveCommand(5.0, -math.inf), 0, None).startswith("non-finite")
    # a write error is judged without a sample or command
    wd4 = make()
    assert check(wd4, None, None, 0, "write: timeout") == "driver error: write: timeout"


def test_stale_needs_stale_cycles_repeats_in_a_row():
    wd = make(stale_cycles=3)
    check(wd, good(10), OK_CMD, 0, None)
    assert check(wd, good(10), OK_CMD, 0, None) is None  # 1st repeat
    assert check(wd, good(10), OK_CMD, 0, None) is None  # 2nd
    assert check(wd, good(11), OK_CMD, 0, None) is None  # new data: the count restarts
    assert check(wd, good(11), OK_CMD, 0, None) is None
    assert check(wd, good(11), OK_CMD, 0, None) is None
    assert wd.fault is None
    cause = check(wd, good(11), OK_CMD, 0, None)  # 3rd repeat in a row
    assert cause is not None and "stale" in cause and "11" in cause and wd.fault == cause


def test_stale_status_bit_counts_as_a_repeat():
    wd = make(stale_cycles=2)
    check(wd, good(1), OK_CMD, 0, None)
    assert check(wd, good(2, status=SensorStatus.STALE), OK_CMD, 0, None) is None
    assert "stale" in check(wd, good(3, status=SensorStatus.STALE), OK_CMD, 0, None)


def test_consecutive_late_cycles():
    wd = make(late_after=2e-4, late_cycles=5, late_max=5e-3)
    f = Feed(wd)
    late = int(0.3 * MS)
    f.clean(4, lateness_ns=late)  # 4 late in a row: not yet
    f.clean(1, lateness_ns=int(0.2 * MS))  # exactly late_after is not late: the run restarts
    f.clean(4, lateness_ns=late)
    assert wd.fault is None
    f.seq += 1
    cause = check(wd, good(f.seq), OK_CMD, late, None)  # the 5th in a row
    assert cause == "5 consecutive late cycles (limit 5)" and wd.fault == cause


def test_one_cycle_later_than_late_max():
    wd = make(late_max=5e-3)
    f = Feed(wd)
    f.clean(3)
    f.clean(1, lateness_ns=5 * MS)  # exactly the limit: not a fault
    f.seq += 1
    cause = check(wd, good(f.seq), OK_CMD, 5 * MS + 1, None)
    assert cause is not None and "late" in cause and "5 ms" in cause and wd.fault == cause


def test_first_cause_stays_latched():
    wd = make()
    f = Feed(wd)
    first = f.bad(status=SensorStatus.TIMEOUT)
    second = f.bad(p11=0.0)
    assert second != first and wd.fault == first and wd.fault_count == 1 and not wd.new_fault
    assert wd.current == second


def test_reset_without_a_fault():
    wd = make()
    Feed(wd).clean(3)
    ok, msg = wd.request_reset()
    assert not ok and "no fault" in msg and wd.fault is None


def test_reset_refused_while_the_cause_is_present():
    wd = make(clear_cycles=5)
    f = Feed(wd)
    cause = f.bad(p11=0.0)
    for _ in range(3):
        ok, msg = wd.request_reset()
        assert not ok and "refused" in msg and "p11" in msg
        f.bad(p11=0.0)
    assert wd.fault == cause
    # a refused reset leaves nothing pending: clean cycles alone never clear the latch
    f.clean(50)
    assert wd.fault == cause and not wd.reset_pending


def test_reset_clears_only_after_clear_cycles_clean_cycles():
    wd = make(clear_cycles=25)
    f = Feed(wd)
    cause = f.bad(status=SensorStatus.TIMEOUT)
    f.clean(1)  # the cause has gone: one clean cycle
    ok, msg = wd.request_reset()
    assert ok and "24 more" in msg and wd.fault == cause and wd.reset_pending
    f.clean(23)  # 24 clean cycles
    assert wd.fault == cause
    f.clean(1)  # the 25th
    assert wd.fault is None and not wd.reset_pending and wd.fault_count == 1


def test_reset_after_enough_clean_cycles_clears_at_once():
    wd = make(clear_cycles=10)
    f = Feed(wd)
    f.bad(p21=math.nan)
    f.clean(10)
    ok, msg = wd.request_reset()
    assert ok and msg == "reset: fault cleared" and wd.fault is None


def test_a_cause_during_the_clearing_restarts_the_count():
    wd = make(clear_cycles=10)
    f = Feed(wd)
    cause = f.bad(p21=math.nan)
    f.clean(1)
    assert wd.request_reset()[0]
    f.clean(5)
    f.bad(x1=1.0)  # the clean run is broken
    f.clean(9)  # 15 clean cycles since the reset, but only 9 since the last cause
    assert wd.fault == cause


def test_relatch_after_a_cleared_fault():
    wd = make(clear_cycles=2)
    f = Feed(wd)
    f.bad(status=SensorStatus.TIMEOUT)
    f.clean(2)
    assert wd.request_reset() == (True, "reset: fault cleared")
    f.clean(3)
    second = f.bad(p11=0.0)
    assert wd.fault == second and wd.new_fault and wd.fault_count == 2


def test_estop_latches_in_the_next_check_and_clears_by_the_same_rules():
    """An operator's estop is the cause of the next judged cycle (whatever the sample), latches
    like any fault, is refused a reset in its own cycle and clears after clear_cycles clean
    cycles; a clean sample never latches one by itself."""
    wd = make(clear_cycles=5)
    f = Feed(wd)
    f.clean(3)
    wd.estop("uid 1000 pid 42")
    assert wd.fault is None  # nothing happens until the loop judges the next cycle
    f.seq += 1
    cause = check(wd, good(f.seq), OK_CMD, 0, None)
    assert cause == wd.fault == "estop (uid 1000 pid 42)" and wd.new_fault and wd.estopped
    ok, msg = wd.request_reset()
    assert not ok and "still present" in msg  # in its own cycle the cause is present
    f.clean(1)
    assert wd.request_reset() == (True, "reset: clears after 4 more clean cycles")
    f.clean(3)
    assert wd.estopped
    f.clean(1)
    assert wd.fault is None and not wd.estopped and wd.fault_count == 1
    f.clean(10)
    assert wd.fault is None  # latched once, not again


def test_an_estop_over_a_latched_fault_keeps_the_first_cause():
    wd = make()
    f = Feed(wd)
    first = f.bad(p11=0.0)
    wd.estop()
    assert f.bad() == "estop"  # the estop is this cycle's cause ...
    assert wd.current == "estop" and wd.fault == first and not wd.estopped  # ... the first stays latched


# --- each fault injected in SIL, through a scenario ------------------------------------------

Ts = 4.0e-4
AT, DUR = 0.1, 0.04  # the fault: cycles 250 .. 349
K_AT, K_END = 250, 350
T_REFUSED, T_RESET = 0.12, 0.144  # resets: one while the cause is present, one after it has gone
CLEAR = 25
REALIGN_TIME = 0.05
SAFE = (5.0, 5.0)  # the default plant.valve.safe_voltage (a non-default one: test_configured_safe_voltage)

FAULTS = {
    "pressure_spike": ([{"at": AT, "kind": "spike", "channel": "p11", "value": 8.0e5, "duration": DUR}], "p11 ="),
    "pressure_drop": ([{"at": AT, "kind": "drop", "channel": "p22", "duration": DUR}], "p22 = 0.000 bar"),
    "encoder_drop": ([{"at": AT, "kind": "drop", "channel": "x1", "duration": DUR}],
                     "encoder channel reported invalid"),
    "encoder_outside_stroke": ([{"at": AT, "kind": "spike", "channel": "x2", "value": 0.05, "duration": DUR}],
                               "outside the stroke"),
    "stale": ([{"at": AT, "kind": "stale", "duration": DUR}], "stale sensor data"),
    "timeout": ([{"at": AT, "kind": "timeout", "duration": DUR}], "sensor timeout"),
    "driver_error": ([{"at": AT, "kind": "driver_error", "duration": DUR}], "driver error: injected driver error"),
    "nan_sample": ([], "x1 is nan"),  # injected below: the config schema refuses NaN values
    "nan_command": ([], "non-finite valve command"),
}


def _scenario(path: Path, name: str, faults: list, commands: list, safe=SAFE, duration: float = 0.3) -> Path:
    sc = {"name": name, "config": str(SIL_YAML), "duration": duration,
          "overrides": {"supervisor": {"realign_time": REALIGN_TIME},
                        "watchdog": {"on_fault": "hold", "clear_cycles": CLEAR},
                        "plant": {"valve": {"safe_voltage": list(safe), "safe_off_centre": safe != SAFE}}},
          "faults": faults, "commands": commands}
    path.write_text(json.dumps(sc))  # JSON is YAML
    return path


def _in_window(t: float) -> bool:
    return AT - 1e-12 <= t < AT + DUR - 1e-12


def _run(kind: str, out: Path, commands: list, monkeypatch: pytest.MonkeyPatch):
    faults = FAULTS[kind][0]
    if kind == "nan_sample":
        orig = SilDriver.read

        def read(self, cycle):
            s = orig(self, cycle)
            if _in_window(self.plant.t):
                s.x1 = math.nan
            return s

        monkeypatch.setattr(SilDriver, "read", read)
    elif kind == "nan_command":
        # the force controller of cylinder 2 computes NaN in the window (a NaN surface gain):
        # the chain itself produces the non-finite command, inside the loop's one step
        compiled = step_module.compiled

        def nan_gain(wd, cycle):
            real = compiled(wd, cycle)
            k2 = cycle.mem[0]["fc2_k"]
            lam = float(k2[fc.K.LAM])

            def stepped(*a):
                k = round(a[14] / Ts)
                k2[fc.K.LAM] = math.nan if K_AT <= k < K_END else lam
                return real(*a)
            return stepped

        monkeypatch.setattr(step_module, "compiled", nan_gain)
    f = _scenario(out.parent / f"{out.name}.yaml", kind, faults, commands)
    ls = load_scenario(f)
    run = run_scenario(ls, out)
    return run, load(out).cycles()


@pytest.fixture(scope="session")
def fault_runs(tmp_path_factory):
    cache: dict = {}

    def get(kind: str):
        if kind not in cache:
            with pytest.MonkeyPatch.context() as mp:
                out = tmp_path_factory.mktemp(kind) / "run"
                cache[kind] = _run(kind, out, [{"at": T_REFUSED, "command": "reset"},
                                               {"at": T_RESET, "command": "reset"}], mp)
        return cache[kind]

    return get


def _first_fault_cycle(kind: str) -> int:
    # stale data is a fault once the sequence number has repeated stale_cycles times
    return K_AT + (WatchdogConfig().stale_cycles - 1 if kind == "stale" else 0)


def _k(tel) -> np.ndarray:
    return np.rint(tel["t"] / Ts).astype(int)


@pytest.mark.parametrize("kind", list(FAULTS))
def test_fault_commands_the_safe_voltages_from_its_cycle(fault_runs, kind):
    run, tel = fault_runs(kind)
    k = _k(tel)
    assert np.array_equal(k, np.arange(len(k)))  # lockstep: every cycle ran
    fault = np.flatnonzero(tel["fault"])
    k_f = _first_fault_cycle(kind)
    assert abs(int(fault[0]) - k_f) <= 1, f"fault at cycle {fault[0]}, injected at {k_f}"
    i0 = int(fault[0])
    assert np.all(tel["fault"][:i0] == 0) and np.all(tel["state"][:i0] != State.FAULT)
    held = slice(i0, int(fault[-1]) + 1)
    assert np.all(tel["fault"][held] == 1)
    assert np.all(tel["state"][held] == State.FAULT)
    assert np.all(tel["u1"][held] == SAFE[0]) and np.all(tel["u2"][held] == SAFE[1])
    assert np.all(tel["pid_enabled"][held] == 0)
    # one fault, with the expected cause, at the time of the first faulted row (a NaN command
    # latches again at the first reset: see test_a_nan_command_relatches_when_the_controller_runs)
    assert len(run.result.faults) == (2 if kind == "nan_command" else 1)
    t_fault, cause = run.result.faults[0]
    assert FAULTS[kind][1] in cause
    assert t_fault == pytest.approx(tel["t"][i0])
    ev = [e for e in run.events if e["event"] == "fault"]
    assert len(ev) == len(run.result.faults) and ev[0]["cause"] == cause


# causes the watchdog sees in the sample: a NaN *command* cannot be seen while the controller is
# off in FAULT (its own test below)
SAMPLE_FAULTS = [k for k in FAULTS if k != "nan_command"]


@pytest.mark.parametrize("kind", SAMPLE_FAULTS)
def test_fault_latches_and_reset_refused_while_present(fault_runs, kind):
    run, tel = fault_runs(kind)
    k = _k(tel)
    # the cause is gone at K_END, the fault stays until the accepted reset clears it
    latched = (k >= K_END) & (k < int(round(T_RESET / Ts)))
    assert latched.sum() > 5
    assert np.all(tel["fault"][latched] == 1) and np.all(tel["state"][latched] == State.FAULT)
    assert np.all(tel["u1"][latched] == SAFE[0]) and np.all(tel["u2"][latched] == SAFE[1])
    resets = [e for e in run.events if e["event"] == "command"]
    assert len(resets) == 2 and all(r["command"] == "reset" and r["source"] == "scenario" for r in resets)
    refused, accepted = resets
    assert refused["t"] == pytest.approx(T_REFUSED) and refused["accepted"] is False
    assert "cause is still present" in refused["message"]
    assert accepted["t"] == pytest.approx(T_RESET) and accepted["accepted"] is True


@pytest.mark.parametrize("kind", SAMPLE_FAULTS)
def test_reset_clears_after_clear_cycles_then_realign_and_tracking(fault_runs, kind):
    run, tel = fault_runs(kind)
    k = _k(tel)
    state, fault = tel["state"], tel["fault"]
    # the cause is gone from K_END on: the CLEAR-th clean cycle clears the accepted reset
    k_clear = K_END + CLEAR - 1
    i0 = int(np.flatnonzero(fault)[0])
    i = int(np.flatnonzero((fault == 0) & (k > i0))[0])
    assert k[i] == k_clear
    assert np.all(fault[i:] == 0)
    assert state[i] == State.REALIGN
    # the sample is judged before the step: the cycle that clears already runs the controller
    assert np.all(tel["state"][:i][k[:i] >= i0] == State.FAULT)
    after = slice(i, None)
    not_safe = (tel["u1"][after] != SAFE[0]) | (tel["u2"][after] != SAFE[1])
    assert not_safe[0] and not_safe.mean() > 0.9
    # REALIGN for realign_time, then TRACKING
    tracking = np.flatnonzero((state == State.TRACKING) & (k > k_clear))
    assert len(tracking) > 0
    j = int(tracking[0])
    assert abs((k[j] - k_clear) - REALIGN_TIME / Ts) <= 1
    assert np.all(state[i:j] == State.REALIGN) and np.all(state[j:] == State.TRACKING)
    tr = [(e["from"], e["to"]) for e in run.events if e["event"] == "transition"]
    assert tr == [("TRACKING", "FAULT"), ("FAULT", "REALIGN"), ("REALIGN", "TRACKING")]
    cleared = [e for e in run.events if e["event"] == "fault cleared"]
    assert len(cleared) == 1 and cleared[0]["t"] == pytest.approx(k_clear * Ts)


def test_a_nan_command_relatches_when_the_controller_runs(fault_runs):
    """In FAULT the controller does not run, so a reset cannot know whether it would still
    produce NaN: the reset is accepted, the controller runs again in that cycle, makes NaN
    again and the fault latches again in the same cycle; the NaN never reaches the valves.
    After the injection window the second reset clears for good."""
    run, tel = fault_runs("nan_command")
    k = _k(tel)
    k_refused, k_reset = int(round(T_REFUSED / Ts)), int(round(T_RESET / Ts))
    assert [(round(t / Ts), "non-finite" in c) for t, c in run.result.faults] == [(K_AT, True), (k_refused, True)]
    assert np.all(np.isfinite(tel["u1"])) and np.all(np.isfinite(tel["u2"]))
    window = (k >= K_AT) & (k < k_reset)
    assert np.all(tel["fault"][window] == 1) and np.all(tel["state"][window] == State.FAULT)
    assert np.all(tel["u1"][window] == SAFE[0]) and np.all(tel["u2"][window] == SAFE[1])
    cmds = [(round(e["t"] / Ts), e["accepted"], e["message"]) for e in run.events if e["event"] == "command"]
    assert cmds == [(k_refused, True, "reset: fault cleared"), (k_reset, True, "reset: fault cleared")]
    tr = [(e["from"], e["to"]) for e in run.events if e["event"] == "transition"]
    assert tr == [("TRACKING", "FAULT"), ("FAULT", "REALIGN"), ("REALIGN", "FAULT"), ("FAULT", "REALIGN"),
                  ("REALIGN", "TRACKING")]
    assert tel["fault"][k == k_reset] == 0 and tel["state"][k == k_reset] == State.REALIGN


@pytest.mark.parametrize("kind", ["pressure_spike", "stale", "driver_error"])
def test_without_a_reset_after_the_cause_the_fault_stays(tmp_path, monkeypatch, kind):
    """Only the refused reset: it must leave nothing pending, the fault stays to the end."""
    run, tel = _run(kind, tmp_path / "run", [{"at": T_REFUSED, "command": "reset"}], monkeypatch)
    i0 = int(np.flatnonzero(tel["fault"])[0])
    assert np.all(tel["fault"][i0:] == 1) and np.all(tel["state"][i0:] == State.FAULT)
    assert np.all(tel["u1"][i0:] == SAFE[0]) and np.all(tel["u2"][i0:] == SAFE[1])
    assert [e["accepted"] for e in run.events if e["event"] == "command"] == [False]


def test_configured_safe_voltage(tmp_path):
    """A non-default plant.valve.safe_voltage is what the valves get (and not the 5 V centre),
    in FAULT and on the exit path alike."""
    safe = (4.9, 5.1)
    f = _scenario(tmp_path / "sc.yaml", "timeout-safe", FAULTS["timeout"][0], [], safe=safe, duration=0.13)
    ls = load_scenario(f)
    assert ls.config.plant.valve.safe_command == safe
    run = run_scenario(ls, tmp_path / "run")
    whole = load(tmp_path / "run")
    assert whole["state"][-1] == State.STOPPED and (whole["u1"][-1], whole["u2"][-1]) == safe
    tel = whole.cycles()
    i0 = int(np.flatnonzero(tel["fault"])[0])
    assert i0 == K_AT
    assert np.all(tel["u1"][i0:] == safe[0]) and np.all(tel["u2"][i0:] == safe[1])
    assert np.all(tel["state"][i0:] == State.FAULT)
    assert np.all((tel["u1"][:i0] != safe[0]) | (tel["u2"][:i0] != safe[1]))
    assert run.result.faults[0][1] == "sensor timeout"
