"""Every bus fault the device emulator injects becomes its named watchdog cause, and the safe
state goes out within one cycle of the fault being detectable (lockstep, `can-emulated`: the
real python-can virtual bus, the driver's own judgement, the loop's watchdog).

The watchdog latches transient errors after `transient_cycles` in a row: 1 here, so the first
bad cycle is the fault (2 for `delay`, whose first cycle is a missing frame and whose second is
the late one). Faults start at t = 0.1 s (cycle 250). When each is detectable:

    a sensor frame fault   the answer to cycle 250's command, read in cycle 251
    a bus or node event    the error frame or heartbeat sent at the fault's start, read in cycle 250
    a silent valve node    the last heartbeat came at 0.09 s: more than heartbeat_timeout (50 ms)
                           after it, cycle 351
"""

from __future__ import annotations

from pathlib import Path

import pytest

from pneuctl import commands
from pneuctl.config import load_config
from pneuctl.runtime.session import Script, Session

REPO = Path(__file__).resolve().parent.parent
Ts = 4.0e-4
SAFE = (5.0, 5.0)
AT = 250  # the fault's start, cycles


class NodeWatch:
    """Per cycle (after the read, before the write): what the valve node holds now, i.e. what
    the previous cycle's write gave it; and commands to submit at given cycles."""

    def __init__(self, submit: dict[int, str] | None = None):
        self.u: dict[int, tuple[float, float]] = {}
        self.state: dict[int, str] = {}
        self.submit = submit or {}
        self.session = None

    def attach(self, session):
        self.session = session

    def __call__(self, k, t):
        emu = self.session.driver.emulator
        self.u[k] = emu.u
        self.state[k] = emu.state_names[emu.state]
        if k in self.submit:
            text = self.submit[k]
            self.session.loop.submit(commands.parse(text), text, source="test")


def run(tmp_path, faults: str, n: int = 600, watchdog: str = "transient_cycles: 1", submit=None):
    p = tmp_path / "faulty.yaml"
    p.write_text(f"extends: {REPO / 'config' / 'can-emulated.yaml'}\n"
                 f"watchdog:\n  on_fault: hold\n  {watchdog}\n"
                 f"can:\n  emulator:\n    faults:\n{faults}")
    cfg = load_config(p)
    watch = NodeWatch(submit)
    with Session.open(cfg, realtime=False, script=Script(before_cycle=watch)) as s:
        res = s.run(n)
        events = list(s.loop.events)
        diag = s.driver.diagnostics()
    return res, watch, events, diag


CASES = [
    # kind, extra event keys, the words of the cause, the cycle it is detectable in
    ("drop", "", "sensor frame missing", AT + 1),
    ("duplicate", "", "sensor frame duplicated", AT + 1),
    ("out_of_order", "", "sensor frame out of order", AT + 1),
    ("corrupt", "", "sensor frame with the wrong length", AT + 1),
    ("error_frame", "", "error frame (protocol violation, bus error", AT + 1),
    ("sensor_fault", "", "the sensor node reports a fault", AT + 1),
    ("stop_sensor", "", "sensor frame missing", AT + 1),
    ("error_passive", "", "error-passive", AT),
    ("node_fault", ", code: 7", "the valve node reports FAULT (code 7)", AT),
    ("bus_off", "", "bus-off", AT),
    ("stop_heartbeat", "", "the valve node is silent", 351),
]


@pytest.mark.parametrize("kind,extra,words,detectable", CASES, ids=[c[0] for c in CASES])
def test_each_bus_fault_is_its_named_cause_and_the_safe_state(tmp_path, kind, extra, words, detectable):
    res, watch, events, diag = run(tmp_path, f"      - {{at: 0.1, kind: {kind}{extra}}}\n")
    assert len(res.faults) == 1, res.faults
    t, cause = res.faults[0]
    assert words in cause, cause
    k = round(t / Ts)
    assert k == detectable  # latched in the cycle it became detectable
    # the loop commanded the safe state in that same cycle ...
    ev = next(e for e in events if e["event"] == "fault")
    assert ev["cause"] == cause
    if kind == "bus_off":
        # ... but a bus-off controller sends nothing: the valve node goes safe by its own
        # command timeout (20 ms), the hardware safe state
        assert diag["bus_state"] == "bus-off" and diag["bus_off"] == 1
        t_safe = next(j for j in sorted(watch.u) if j >= k and watch.u[j] == SAFE)
        assert watch.state[t_safe] == "TIMEOUT"
        assert (t_safe - k) * Ts == pytest.approx(0.02, abs=2 * Ts)
    else:
        # ... and the node has it from that write on: the next cycle's view of it is safe
        assert watch.u[k + 1] == SAFE and all(watch.u[j] == SAFE for j in range(k + 1, 600))
        assert watch.u[k] != SAFE or kind in ("node_fault",)  # it was driving the valves before
    if kind == "node_fault":
        assert watch.state[k] == "FAULT" and watch.u[k] == SAFE  # the node went safe by itself at once


def test_delay_is_a_late_frame(tmp_path):
    res, watch, events, diag = run(tmp_path, "      - {at: 0.1, kind: delay, delay: 5.0e-4}\n",
                                   watchdog="transient_cycles: 2")
    t, cause = res.faults[0]
    # cycle 251: the answer to 250 is not in yet (missing); cycle 252: it arrives, a cycle late
    assert round(t / Ts) == AT + 2
    assert "2 consecutive transient driver errors" in cause and "last: can: sensor frame late" in cause
    assert "answers command" in cause
    assert watch.u[AT + 3] == SAFE
    assert diag["late"] >= 1 and diag["missing"] >= 1


def test_transient_faults_follow_the_policy(tmp_path):
    """With the default policy (3 in a row), one dropped frame is counted, not a fault; three are."""
    res, _, events, diag = run(tmp_path, "      - {at: 0.1, kind: drop, duration: 0}\n", watchdog="stale_cycles: 3")
    assert res.faults == [] and diag["missing"] == 1 and diag["lost_samples"] == 1
    res, _, _, _ = run(tmp_path, "      - {at: 0.1, kind: drop, duration: 0.0011}\n", watchdog="stale_cycles: 3")
    assert len(res.faults) == 1 and "3 consecutive transient driver errors" in res.faults[0][1]


def test_a_node_fault_is_reset_in_two_steps(tmp_path):
    """The node holds FAULT until a command with Reset arrives after its cause is gone; the
    first reset sends it (and is refused while the heartbeat still says FAULT), the second
    clears the latch once the heartbeat says OPERATIONAL."""
    res, watch, events, diag = run(tmp_path, "      - {at: 0.1, kind: node_fault, duration: 0.02}\n", n=1000,
                                   submit={400: "reset", 500: "reset"})
    replies = [e for e in events if e["event"] == "command"]
    assert not replies[0]["accepted"] and "the valve node holds FAULT: a reset goes to it" in replies[0]["message"]
    assert replies[1]["accepted"], replies[1]
    assert watch.state[401] == "OPERATIONAL"  # the node took the Reset with cycle 400's command
    cleared = next(e["t"] for e in events if e["event"] == "fault cleared")
    assert 0.2 <= cleared < 0.22  # at the second reset: the clean cycles since the heartbeat count
    assert watch.u[999] != SAFE  # control is back
    assert diag["resets_sent"] == 2


def test_bus_off_recovers_after_the_restart(tmp_path):
    """Bus-off, then the controller restarts (CAN_ERR_RESTARTED): the node has timed out in the
    meantime; a reset is refused while the bus is off, then goes through in two steps."""
    res, watch, events, diag = run(tmp_path, "      - {at: 0.1, kind: bus_off, duration: 0.05}\n", n=1200,
                                   submit={300: "reset", 600: "reset", 700: "reset"})
    replies = [e for e in events if e["event"] == "command"]
    assert "still bus-off" in replies[0]["message"] and not replies[0]["accepted"]
    assert "holds TIMEOUT" in replies[1]["message"] and not replies[1]["accepted"]
    assert replies[2]["accepted"]
    assert diag["bus_state"] == "error-active" and diag["bus_off"] == 1
    assert watch.state[1199] == "OPERATIONAL" and watch.u[1199] != SAFE
