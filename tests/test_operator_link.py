"""The loop's end of the operator link (pneuctl/operator/server/link.py), in-process on a lockstep
loop: a command the server side writes is applied in the cycle whose hook read it, its reply
comes back with that cycle; the status block (a seqlock in shared memory) holds the loop's
values; the loop's wake-latency ring lives in the shared memory; a reply pipe nobody reads
drops lines (counted) and the loop goes on."""

from __future__ import annotations

import os
from pathlib import Path

from pneuctl import commands
from pneuctl.config import load_config
from pneuctl.operator.server.link import STATUS_EVERY, LoopSide, ServerSide, shared_size
from pneuctl.runtime.session import Script, Session

SIL = Path(__file__).resolve().parent.parent / "config" / "sil.yaml"


def link_pair(ring: int):
    fd = os.memfd_create("test-operator-link")
    os.ftruncate(fd, shared_size(ring))
    cmd_r, cmd_w = os.pipe()
    reply_r, reply_w = os.pipe()
    os.set_blocking(cmd_r, False)
    os.set_blocking(reply_w, False)
    os.set_blocking(reply_r, False)
    loop_side = LoopSide(fd, ring, cmd_r, reply_w)
    server_side = ServerSide(fd, ring, cmd_w, reply_r)
    os.close(fd)
    return loop_side, server_side


def test_commands_replies_and_status_through_the_link():
    cfg = load_config(SIL)
    ls, ss = link_pair(ring=1000)
    tokens = {}
    statuses = {}

    def script(k, t):
        if k == 100:
            tokens["torque"] = ss.submit(commands.SetTorque(0.25), "set torque 0.25", "test", {"uid": 1})
        if k == 101:
            tokens["estop"] = ss.submit(commands.EStop(), "estop", "test", {"uid": 1})
        if k % STATUS_EVERY == 1:  # the block the hook of cycle k - 1 wrote
            statuses[k - 1] = ss.status()

    ls.chain = script  # runs first in the hook: a command written there is read in the same cycle
    with Session.open(cfg, realtime=False, script=Script(before_cycle=ls), keep_stats=1000) as s:
        loop = s.loop
        assert loop.stat_latency.base is not None  # the ring is the shared one
        seen = {}
        inner = ls.chain

        def spy(k, t):
            inner(k, t)
            seen[k] = s.cycle.setpoints.tau_d_f

        ls.chain = spy
        s.run(400)
        ls.close()
    msgs = ss.messages()
    replies = {m["token"]: m for m in msgs if "token" in m}
    assert replies[tokens["torque"]] == {"token": tokens["torque"], "ok": True, "cycle": 100,
                                         "message": "desired contact torque 0.25 N m"}
    assert replies[tokens["estop"]]["cycle"] == 101 and replies[tokens["estop"]]["ok"]
    assert seen[100] == 0.0 and seen[101] == 0.25
    # the loop logged neither (the server does, with the reply); the fault it caused, it did
    assert not [e for e in loop.events if e["event"] == "command"]
    assert [e["cause"] for e in loop.events if e["event"] == "fault"] == ["estop (test)"]
    events = [m["event"] for m in msgs if "event" in m]
    assert any(e["event"] == "fault" for e in events)
    st = statuses[75]
    assert st["k"] == 75 and st["fault"] is None and st["running"] == 1.0 and st["stiffness"] == 0.25
    st = statuses[125]
    assert st["tau_d_f"] == 0.25 and st["fault"] == "estop (test)" and st["state"] == 9
    last = ss.status()  # close() publishes a last block: the loop stopped
    assert last["running"] == 0.0 and last["k"] == 400
    assert ss.messages() is None  # EOF: the loop's end is closed


def test_a_reply_pipe_nobody_reads_drops_and_the_loop_goes_on():
    cfg = load_config(SIL)
    ls, ss = link_pair(ring=0)

    def flood(k, t):
        if k < 3000:
            ss.submit(commands.SetTorque(0.1 if k % 2 else 0.0), "set torque", "test", {})

    ls.chain = flood
    with Session.open(cfg, realtime=False, script=Script(before_cycle=ls)) as s:
        s.run(3000)
    assert s.loop.result.cycles == 3000
    assert ls.replies_dropped > 0  # a pipe holds 64 KiB: most of 3000 replies could not be written
    ls.close()


def test_a_loop_that_does_not_read_makes_submit_refuse_instead_of_block():
    ls, ss = link_pair(ring=0)
    tokens = [ss.submit(commands.SetTorque(0.1), "set torque 0.1", "test", {}) for _ in range(2000)]
    assert tokens[0] == 1 and None in tokens  # the pipe filled: refused, never blocked
    sent = [t for t in tokens if t is not None]
    assert sent == list(range(1, len(sent) + 1)) and ss.counter[0] == len(sent)
    ls.close()


def test_an_estop_and_a_stop_get_through_a_full_command_pipe():
    """A loop that stalled while clients kept commanding leaves its pipe full: an estop and a
    stop then go through the emergency slots, and the hook of the next cycle applies them
    (two estops counted before the loop looked become one, answered for both)."""
    cfg = load_config(SIL)
    ls, ss = link_pair(ring=0)
    slots = {}

    def stalled(k, t):
        if k == 100:
            while ss.submit(commands.SetTorque(0.1), "set torque 0.1", "test", {}) is not None:
                pass  # the pipe is full now
            assert ss.submit(commands.EStop(), "estop", "test", {}) is None
            slots["estop"] = [ss.submit_emergency(commands.EStop()), ss.submit_emergency(commands.EStop())]
            slots["torque"] = ss.submit_emergency(commands.SetTorque(0.1))  # no slot: refused as before
        if k == 200:
            slots["stop"] = ss.submit_emergency(commands.Stop())

    ls.chain = stalled
    with Session.open(cfg, realtime=False, script=Script(before_cycle=ls)) as s:
        s.run(400)
        loop = s.loop
        ls.close()
    assert slots["estop"] == [(0, 1), (0, 2)] and slots["torque"] is None and slots["stop"] == (1, 1)
    replies = [m for m in iter(ss.messages, None) for m in m if isinstance(m.get("token"), list)]
    assert [(r["token"], r["ok"], r["cycle"]) for r in replies] == [([0, 2], True, 100), ([1, 1], True, 200)]
    faults = [e for e in loop.events if e["event"] == "fault"]
    assert faults[0]["cause"].startswith("estop (operator, emergency slot") and abs(faults[0]["t"] - 0.04) < 1e-9
    assert loop.result.stopped_by == "stop command" and loop.result.cycles == 201  # ended after the stop


def test_status_events_keep_transitions_and_commands_in_view_of_overrun_summaries(tmp_path):
    """On a busy host an overrun summary and the driver's changed counters come every second;
    status (and watch) show the last events without the overruns (their counts are status
    fields) and with only the latest diagnostics, so a transition stays in view."""
    import socket

    from pneuctl.config import OperatorConfig
    from pneuctl.control.limits import JointLimits
    from pneuctl.operator.server.server import OperatorServer

    cfg = load_config(SIL)
    _, ss = link_pair(ring=100)
    listen = socket.socket(socket.AF_UNIX)
    listen.bind(str(tmp_path / "s.sock"))
    server = OperatorServer(listen, ss, OperatorConfig(), JointLimits.from_config(cfg), period=4e-4, console=False)
    try:
        server.status.recent.add({"t": 1.0, "event": "transition", "from": "TRACKING", "to": "CONTACT"})
        for i in range(20):
            server.status.recent.add({"t": 2.0 + i, "event": "overruns", "missed_cycles": 3})
            server.status.recent.add({"t": 2.0 + i, "event": "diagnostics", "lost_samples": 3 * i})
        events = server.status.snapshot(clients=0)["events"]
        assert [e["event"] for e in events] == ["transition", "diagnostics"]
        assert events[1]["lost_samples"] == 57  # the latest
    finally:
        listen.close()


def _resident_kb(addr: int) -> int:
    """Rss of this process's mapping that holds address `addr` (/proc/self/smaps)."""
    inside = False
    for line in open("/proc/self/smaps"):
        head = line.split()[0]
        if "-" in head and ":" not in head:
            lo, hi = (int(x, 16) for x in head.split("-"))
            inside = lo <= addr < hi
        elif inside and line.startswith("Rss:"):
            return int(line.split()[1])
    raise AssertionError(f"no mapping holds {addr:#x}")


def test_the_server_keeps_only_the_p99_windows_pages_of_the_latency_ring_resident():
    """The status p99 reads a window that slides through the whole shared ring; the server's
    resident memory must not keep every page the window passed (it grew ~2 KB a request, to
    the ring's 16 MiB) and the values it reads must be the loop's."""
    import mmap

    import numpy as np

    from pneuctl.operator.server.link import RING_AT
    from pneuctl.operator.server.status import P99_WINDOW

    ring = 1 << 16  # 512 KiB
    ls, ss = link_pair(ring)
    loop_ring = np.frombuffer(ls.mm, dtype=np.int64, count=ring, offset=RING_AT)
    loop_ring[:] = np.arange(ring)  # what the loop wrote: every page of the ring is in use
    base = ss.latency.__array_interface__["data"][0] - RING_AT
    window_kb = (8 * P99_WINDOW // mmap.PAGESIZE + 2) * mmap.PAGESIZE // 1024
    peak = 0
    for first in range(0, 2 * ring, P99_WINDOW // 2):  # two laps, wrapping included
        got = ss.latencies(first, P99_WINDOW)
        assert np.array_equal(got, np.arange(first, first + P99_WINDOW) % ring)
        peak = max(peak, _resident_kb(base))
    header_kb = RING_AT // 1024
    assert peak <= header_kb + window_kb, (peak, header_kb, window_kb)  # not the ring's 512 KiB
    assert _resident_kb(loop_ring.__array_interface__["data"][0]) >= ring * 8 // 1024  # the loop's own stays
    ls.close()
