"""The command port (pneuctl/runtime/command_port.py): latest wins within a kind, one slot per
kind, every request answered exactly once (taken at a cycle, or superseded), safe to fill
from another thread while the loop takes; and the telemetry channels declared once with
their sources (pneuctl/runtime/channels.py)."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from hal.contract import GroundTruth, SensorSample
from pneuctl import commands
from pneuctl.config import load_config
from pneuctl.control.cycle import Out
from pneuctl.control.layout import length
from pneuctl.runtime.channels import CONTROL_CHANNELS, LoopStats, channels, row_function
from pneuctl.runtime.command_port import CommandPort, Request
from pneuctl.runtime.session import Session

REPO = Path(__file__).resolve().parent.parent


def req(port: CommandPort, cmd) -> Request:
    r = Request(port.next_id(), cmd, repr(cmd))
    port.submit(r)
    return r


def drain(port: CommandPort) -> list[Request]:
    port.pending = False
    out = []
    while (r := port.take()) is not None:
        out.append(r)
    return out


def test_latest_wins_within_a_kind_and_the_loser_is_told():
    port = CommandPort()
    a = req(port, commands.SetTorque(0.1))
    b = req(port, commands.SetTorque(0.2))
    assert port.pending
    taken = drain(port)
    assert [r.id for r in taken] == [b.id]
    (sup,) = list(port.replies)
    assert sup.id == a.id and not sup.ok and sup.cycle is None and f"superseded by request {b.id}" in sup.message
    assert drain(port) == [] and port.take() is None


def test_one_slot_per_kind_taken_in_a_fixed_order():
    port = CommandPort()
    t = req(port, commands.SetTorque(0.3))
    i = req(port, commands.SetImpedance(stiffness=0.5))
    p = req(port, commands.SetPosition(0.1))
    s = req(port, commands.Stop())
    r = req(port, commands.Reset())
    tr = req(port, commands.SetTrajectory(0.1, 1.0))
    m = req(port, commands.SetMode("impedance"))
    e = req(port, commands.EStop())
    assert [x.id for x in drain(port)] == [e.id, s.id, r.id, m.id, i.id, t.id, p.id, tr.id]
    assert list(port.replies) == []  # nothing superseded: different kinds never overwrite each other


def test_the_reply_queue_is_bounded_and_counts_what_it_pushed_out():
    from pneuctl.runtime.command_port import Reply

    port = CommandPort(reply_capacity=4)
    for n in range(10):
        port.reply(Request(n, commands.Stop()), Reply(n, True, n))
    assert [r.id for r in port.replies] == [6, 7, 8, 9] and port.replies_dropped == 6
    assert port.wait_reply(8, timeout=0.0).cycle == 8 and port.wait_reply(2, timeout=0.0) is None


def test_a_sender_with_its_own_queue_gets_its_replies_there_superseded_ones_included():
    from collections import deque

    port = CommandPort()
    mine: deque = deque()
    first = Request(port.next_id(), commands.SetTorque(0.1), reply_to=mine)
    second = Request(port.next_id(), commands.SetTorque(0.2), reply_to=mine)
    other = Request(port.next_id(), commands.SetPosition(0.1))
    for r in (first, second, other):
        port.submit(r)
    assert [(r.id, r.ok) for r in mine] == [(first.id, False)]  # superseded before the loop took it
    for r in drain(port):
        port.reply(r, commands_reply(r.id, 7))
    assert [(r.id, r.ok) for r in mine] == [(first.id, False), (second.id, True)]  # not the other sender's
    assert {r.id for r in port.replies} == {first.id, second.id, other.id}


def test_every_request_is_answered_exactly_once_under_a_concurrent_writer():
    """A writer thread floods the port while this thread plays the loop; afterwards each id has
    exactly one fate: taken (then the loop replies) or superseded (the port replied)."""
    port = CommandPort(reply_capacity=100_000)
    n = 20_000
    kinds = [commands.SetTorque(0.1), commands.SetImpedance(stiffness=0.3), commands.SetPosition(0.0)]
    ids = []

    def writer():
        for j in range(n):
            ids.append(req(port, kinds[j % 3]).id)

    th = threading.Thread(target=writer)
    th.start()
    taken = []
    cycle = 0
    while th.is_alive() or port.pending:
        if port.pending:
            for r in drain(port):
                taken.append(r.id)
                port.reply(r, commands_reply(r.id, cycle))
        cycle += 1
    th.join()
    taken += [r.id for r in drain(port)]
    superseded = [r.id for r in port.replies if not r.ok]
    assert sorted(taken + superseded) == sorted(ids) and len(ids) == n
    assert not set(taken) & set(superseded)
    assert len(taken) >= 3  # the loop did take some (the last of each kind at least)


def commands_reply(i, cycle):
    from pneuctl.runtime.command_port import Reply

    return Reply(i, True, cycle, "ok")


def test_commands_reach_a_running_loop_and_report_their_cycle():
    """From another thread, into a lockstep loop: the reply names the cycle the command took
    effect at, and that cycle's recorded set point shows it."""
    cfg = load_config(REPO / "config" / "sil.yaml")
    got = {}
    with Session.open(cfg, realtime=False) as s:
        loop = s.loop
        seen: dict[int, float] = {}

        def hook(k, t):
            seen[k] = s.cycle.setpoints.tau_d_f
            if k == 200:
                th = threading.Thread(target=lambda: got.update(
                    r=loop.submit(commands.SetTorque(0.25), "set torque 0.25", source="thread")))
                th.start()
                th.join()

        loop.before_cycle = hook
        s.run(400)
        reply = loop.port.wait_reply(got["r"].id, timeout=1.0)
    assert reply.ok and reply.cycle == 200
    assert seen[200] == 0.0 and seen[201] == 0.25  # applied at the boundary of cycle 200 (after its hook)
    ev = [e for e in loop.events if e["event"] == "command"]
    assert ev == [{"t": pytest.approx(200 * 4e-4), "event": "command", "id": got["r"].id,
                   "command": "set torque 0.25", "source": "thread", "accepted": True,
                   "message": "desired contact torque 0.25 N m", "cycle": 200}]


# --- channels ---------------------------------------------------------------------------------


class Bag:
    """An object whose every attribute path resolves to a distinct number."""

    def __init__(self, prefix: str, values: dict):
        self._prefix, self._values = prefix, values

    def __getattr__(self, name):
        path = f"{self._prefix}.{name}"
        if any(k.startswith(path + ".") for k in self._values):
            return Bag(path, self._values)
        return self._values[path]


def test_every_named_channel_holds_the_value_of_its_source():
    chans = channels(ground_truth=True)
    values = {ch.source: 1000 + i for i, ch in enumerate(chans)}
    outputs = [0.0] * length(Out)
    for m in Out:
        if f"o.{m.name}" in values:
            outputs[int(m)] = float(values[f"o.{m.name}"])
    row = row_function(chans)(outputs, Bag("s", values), Bag("L", values), Bag("g", values))
    assert len(row) == len(chans)
    for ch, v in zip(chans, row):
        assert v == values[ch.source], ch.name
    assert {ch.name for ch in CONTROL_CHANNELS} == {m.name for m in Out if m.dtype}  # one declaration


def test_the_sources_name_real_attributes(tmp_path):
    """Every source resolves on the real objects (a renamed attribute fails here, not at run time)."""
    cfg = load_config(REPO / "config" / "sil.yaml")
    with Session.open(cfg, realtime=False) as s:
        s.run(3)
        loop = s.loop
        row = loop.row(s.cycle.o.tolist(), loop.sample, loop.stats_row, s.driver.truth())
    by_name = dict(zip([c.name for c in loop.channels], row))
    assert by_name["q"] == s.cycle.est.q and by_name["tank_energy"] == s.cycle.tank.T
    assert by_name["p12"] == loop.sample.p12 and by_name["xp2"] == loop.sample.x2
    assert by_name["sample_index"] == loop.sample.index and by_name["state"] == s.cycle.sup.state


def test_a_source_must_be_an_output_or_an_attribute_path():
    from pneuctl.recording.telemetry import Channel

    for bad in ("__import__('os').system('x')", "s.p11 + 1", "x.q", "s..q", "s.q()", "o.q.x", "c.est.q"):
        with pytest.raises(ValueError, match="source must be an output"):
            row_function([Channel("a", "", "", "f8", bad)])
    with pytest.raises(ValueError, match="not an output of the cycle"):
        row_function([Channel("a", "", "", "f8", "o.nothing")])
    with pytest.raises(ValueError, match="declared twice"):
        row_function([Channel("a", "", "", "f8", "o.t"), Channel("a", "", "", "f8", "o.q")])


def test_ground_truth_channels_only_with_ground_truth():
    names = {c.name for c in channels(False)}
    assert "q_true" not in names and "q" in names
    assert {c.name for c in channels(True)} - names == {"tau_contact", "contact", "q_true", "dq_true",
                                                        "F_t1_true", "F_t2_true"}
    assert LoopStats().rows_dropped == 0 and GroundTruth().q == 0.0 and SensorSample().valid == 63
