"""The operator server's own bounds (pneuctl/operator/server/server.py), in this process against
a fake loop's end of the link (tests/operator_server.py): a commanding user's estop and stop
get through a table full of observers, slow ones included; every structure a client can make
grow stays bounded; raw traffic of every bad kind gets one line each and never reaches the
loop. Counts and contents only, no times."""

from __future__ import annotations

import json
import select
import socket
import time

from operator_server import ServedLoop

from pneuctl.operator.client import Client
from pneuctl.operator.server.access import COMMAND, OBSERVE
from pneuctl.operator.server.server import COMMAND_RESERVE


def raw(path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(str(path))
    s.settimeout(60)
    return s


def lines_until_closed(s: socket.socket) -> list[dict]:
    """Every line the server sent on `s` until it closed it."""
    f = s.makefile("rb")
    out = []
    try:
        for line in f:
            out.append(json.loads(line))
    except ConnectionResetError:
        pass
    return out


def slow_observers(s: ServedLoop, n: int, requests: int = 200) -> list[socket.socket]:
    """n connections that each ask for status `requests` times and never read a reply; returns
    once the server has answered them all (its replies wait in their sockets and buffers)."""
    obs = [raw(s.path) for _ in range(n)]
    for o in obs:
        o.sendall(b'{"id": 1, "command": "status"}\n' * requests)
    s.wait(lambda: s.server.requests >= n * requests, "the observers' requests read")
    return obs


def test_estop_and_stop_get_through_a_table_full_of_slow_observers(tmp_path):
    with ServedLoop(tmp_path, max_clients=8, rate=10000, burst=10000) as s:
        obs = slow_observers(s, 8)
        assert len(s.server.clients) == 8
        with Client.connect(s.path) as c, Client.connect(s.path) as d:  # each one takes a slot
            r = c.request("estop")
            assert r["ok"] and r["message"] == "estop: taken", r
            assert d.request("stop")["ok"]
        assert [t for t, _ in s.taken] == ["estop", "stop"]
        # two observers made room, each told why in its last line; the others stay connected
        evicted = []
        for o in obs:
            o.shutdown(socket.SHUT_WR)  # the server sees EOF on the rest and closes them too
            got = lines_until_closed(o)
            if got[-1]["id"] is None:
                evicted.append(got[-1]["error"])
            assert all(r.get("ok") for r in got[:-1] if r["id"] is not None)
        assert evicted == ["closed to make room for a commanding client: 8 connections at most "
                           "(operator.max_clients), and this one was the longest idle observer"] * 2


def test_estop_and_stop_get_through_a_full_command_pipe(tmp_path):
    """A loop that stalled while clients kept commanding: its pipe is full (of resets, whose
    frames are as long as an estop's, so no estop fits), a set point is refused as before, an
    estop and a stop go through the emergency slots and are taken when the loop reads again;
    two estops counted before it looked are both answered by its one reply."""
    with ServedLoop(tmp_path, rate=10000, burst=10000) as s:
        s.stall()
        flood = raw(s.path)
        flood.sendall(b'{"command": "reset"}\n' * 1000)
        s.wait(lambda: s.server.requests >= 1000 and s.server.refused, "the pipe full of resets")
        with Client.connect(s.path) as c:
            r = c.request("set torque 0.1")
            assert r["error"] == "the loop is not taking commands now (its queue is full); try again", r
        a, b, d = raw(s.path), raw(s.path), raw(s.path)
        a.sendall(b'{"id": 1, "command": "estop"}\n')
        b.sendall(b'{"id": 2, "command": "estop"}\n')
        d.sendall(b'{"id": 3, "command": "stop"}\n')
        s.wait(lambda: len(s.server.emergency[0]) == 2 and len(s.server.emergency[1]) == 1, "three counted")
        s.resume()
        replies = [json.loads(x.makefile("rb").readline()) for x in (a, b, d)]
        assert [(r["id"], r["ok"], r.get("message")) for r in replies] == [
            (1, True, "estop: taken"), (2, True, "estop: taken"), (3, True, "stop: taken")], replies
        assert [t for t, _ in s.taken if t != "reset"] == ["estop", "stop"]  # the two estops were one
        assert not s.server.emergency[0] and not s.server.emergency[1]  # nothing left owed
        for x in (a, b, d, flood):
            x.close()


def test_commanders_evict_observers_and_get_a_reserve_but_observers_never_evict(tmp_path, monkeypatch):
    """An observe-level peer at a full table is refused; a command-level one evicts the client
    with the least claim to its slot (observe level first), never one whose command waits for
    the loop; when every slot has one waiting, it gets one of COMMAND_RESERVE slots beyond
    max_clients, and only then is refused."""
    from pneuctl.operator.server import server as srv

    levels: list[str] = []  # the level of each next connection, in order (all peers here are this process)
    monkeypatch.setattr(srv, "access_level", lambda peer, op, owner_uid=None: levels.pop(0))
    with ServedLoop(tmp_path, max_clients=2, rate=10000, burst=10000) as s:
        levels += [OBSERVE, COMMAND]
        watcher, cmd = raw(s.path), raw(s.path)
        s.wait(lambda: len(s.server.clients) == 2, "two clients")
        levels.append(OBSERVE)
        assert lines_until_closed(raw(s.path)) == [
            {"id": None, "ok": False, "error": "too many clients: 2 are connected (operator.max_clients 2)"}]
        levels.append(COMMAND)
        newcomer = raw(s.path)
        assert lines_until_closed(watcher)[-1]["error"].startswith("closed to make room for a commanding client")
        s.hold()  # the loop takes commands and answers none: every slot's command waits
        conns = [cmd, newcomer]
        for i in range(2 + COMMAND_RESERVE):
            if i >= 2:
                levels.append(COMMAND)
                conns.append(raw(s.path))
            conns[i].sendall(b'{"id": 5, "command": "set torque 0.1"}\n')
            s.wait(lambda: len(s.server.waiting) == i + 1, f"{i + 1} commands waiting")  # noqa: B023
        assert len(s.server.clients) == 2 + COMMAND_RESERVE
        levels.append(COMMAND)
        assert lines_until_closed(raw(s.path)) == [
            {"id": None, "ok": False, "error": "too many clients: 4 are connected (operator.max_clients 2)"}]
        s.release()
        for c in conns:
            assert json.loads(c.makefile("rb").readline())["ok"]
            c.close()


# --- raw traffic ---------------------------------------------------------------------------------

ALLOWED = 'a request is one JSON object a line, e.g. {"id": 1, "command": "status"}'
RAW = [  # (line, the start of the error; None: answered ok)
    (b"\x00\x01\x02\xff\x80", "request: not UTF-8 (byte 0xff at 3); " + ALLOWED),
    (b"\x00" * 100, "request: not JSON (Expecting value at character 0); " + ALLOWED),
    (b"\xff\xfe\xfd{}", "request: not UTF-8 (byte 0xff at 0)"),
    (b"", "request: not JSON (Expecting value at character 0)"),
    (b"   ", "request: not JSON (Expecting value at character 3)"),
    (b"[" * 4000, "request: not JSON (maximum recursion depth exceeded"),
    (b'{"id":1,"command":"status"}{"id":2}', "request: not JSON (Extra data at character 27)"),
    (b'"status"', "request: a JSON string, not an object; " + ALLOWED),
    (b"null", "request: a JSON null, not an object"),
    (b"[1, 2]", "request: a JSON array, not an object"),
    (b"42", "request: a JSON number, not an object"),
    (b'{"id": 1.5, "command": "status"}', "request: id must be an integer or a string (got '1.5')"),
    (b'{"id": 1e400, "command": "status"}', "request: id must be an integer or a string (got 'Infinity')"),
    (b'{"id": NaN, "command": "status"}', "request: id must be an integer or a string (got 'NaN')"),
    (b'{"id": true, "command": "status"}', "request: id must be an integer or a string (got 'true')"),
    (b'{"id": [1], "command": "status"}', "request: id must be an integer or a string (got '[1]')"),
    (b'{"id": ' + b"9" * 1000 + b', "command": "status"}', "request: id must be an integer of at most 18 digits"),
    (b'{"id": "' + b"x" * 100 + b'", "command": "status"}', "request: id longer than 64 characters"),
    (b'{"id": 1}', 'request: needs "command": a string (got \'null\'); ' + ALLOWED),
    (b'{"id": 1, "command": ["estop"]}', 'request: needs "command": a string (got \'["estop"]\')'),
    (b'{"id": 1, "command": 7}', 'request: needs "command": a string (got \'7\')'),
    (b'{"id": 1, "command": ""}', "command: unknown command ''"),
    (b'{"id": 1, "command": "status\\u0000"}', "command: unknown command 'status\\x00'"),
    (b'{"id": 1, "command": "set torque nan"}', "torque: must be finite (got 'nan')"),
    (b'{"id": 1, "command": "set torque -inf"}', "torque: must be finite (got '-inf')"),
    (b'{"id": 1, "command": "set torque 1e999"}', "torque: must be finite (got '1e999')"),
    (b'{"id": 1, "command": "set torque 1e300"}', "torque: must be in [-0.522, 0.522] N m"),
    (b'{"id": 1, "command": "set torque 0.3Nm"}', "torque: must be a number (got '0.3Nm')"),
    (b'{"id": 1, "command": "set torque 300mNm"}', "torque: must be a number (got '300mNm')"),
    (b'{"id": 1, "command": "set torque 0.3 N m"}', "set torque: needs one value in N m"),
    (b'{"id": 1, "command": "set position 10deg"}', "position: must be a number (got '10deg')"),
    (b'{"id": 1, "command": "set torque"}', "set torque: needs a value in N m first (got nothing)"),
    (b'{"id": 1, "command": "set torque \'\'"}', "torque: must be a number (got '')"),
    (b'{"id": 1, "command": "set impedance --stiffness NaN"}', "stiffness: must be finite (got 'NaN')"),
    (b'{"id": 1, "command": "set trajectory --to 0.1 --duration 0"}', "duration: must be > 0 s (got 0)"),
    (b'{"id": 1, "command": "set trajectory --to 0.1 --duration 1e300"}', "duration: must be <= 600"),
    (b'{"id": 1, "command": "set torque 0.1 --sine 0.1,inf"}', "sine frequency: must be finite (got 'inf')"),
    (b'{"id": 1, "command": "set torque ' + b"1" * 300 + b'"}', "command: longer than 256 characters (got 311)"),
    (b'{"id": 1, "command": "estop now"}', "estop: takes no arguments (got now)"),
    (b'{"id": 1, "command": "status", "events": "no"}', None),
    (b'\xef\xbb\xbf{"id": 1, "command": "status"}', None),  # a UTF-8 byte order mark
    (b'{"id": 1, "command": "status"}\r', None),
    (b'{"id": -0, "command": "status"}', None),
]


def test_raw_traffic_of_every_bad_kind_gets_one_line_each_and_never_reaches_the_loop(tmp_path):
    with ServedLoop(tmp_path, rate=10000, burst=10000) as s:
        sock = raw(s.path)
        f = sock.makefile("rb")
        sock.sendall(b"".join(line + b"\n" for line, _ in RAW))  # pipelined: one reply a line, in order
        for line, want in RAW:
            r = json.loads(f.readline())
            if want is None:
                assert r["ok"] and "status" in r, (line, r)
            else:
                assert not r["ok"] and r["error"].startswith(want) and "\n" not in r["error"], (line, r)
                assert len(r["error"]) < 700
        # a half line, then the connection closed: nothing of it is taken
        half = raw(s.path)
        half.sendall(b'{"id": 1, "command": "est')
        half.close()
        sock.sendall(b'{"id": 2, "command": "status"}\n')
        assert json.loads(f.readline())["id"] == 2
        s.wait(lambda: len(s.server.clients) == 1, "the half line's connection closed")
        assert s.taken == []  # nothing reached the loop
        sock.close()


def test_a_client_that_never_reads_is_closed_and_audited_and_others_are_served(tmp_path):
    from pneuctl.operator.server.server import MAX_OUT

    events = tmp_path / "events.jsonl"
    with ServedLoop(tmp_path, events=events, rate=10000, burst=10000) as s:
        deaf = raw(s.path)
        deaf.setblocking(False)
        end = time.monotonic() + 120
        while s.server.requests == 0 or s.server.clients:  # status requests until the server closes it
            assert time.monotonic() < end, "never closed"
            try:
                deaf.send(b'{"id": 1, "command": "status"}\n' * 100)
            except BlockingIOError:
                select.select([], [deaf], [], 0.05)  # its buffer is full: until the server reads more
            except OSError:
                break
        s.wait(lambda: not s.server.clients, "the deaf client closed")
        with Client.connect(s.path) as c:
            assert c.status()["cycle"] == 100
        text = events.read_text()
        assert f"at most {MAX_OUT}): closed" in text and "does not read its replies" in text
        deaf.close()


def test_an_idle_connection_is_told_why_it_is_closed(tmp_path):
    with ServedLoop(tmp_path, idle_timeout=0.2) as s:
        assert lines_until_closed(raw(s.path)) == [{"id": None, "ok": False, "error": "idle for 0.2 s: closed"}]


def test_a_flood_of_refused_connections_is_summed_in_the_audit_trail(tmp_path, monkeypatch):
    from pneuctl.operator.server import server as srv
    from pneuctl.operator.server.server import DOOR_BURST

    monkeypatch.setattr(srv, "access_level", lambda peer, op, owner_uid=None: None)  # nobody may connect
    events = tmp_path / "events.jsonl"
    n = 300
    with ServedLoop(tmp_path, events=events) as s:
        for _ in range(n):
            got = lines_until_closed(raw(s.path))
            assert len(got) == 1 and got[0]["error"].startswith("access refused: uid")

        def audited():
            lines = [json.loads(x) for x in events.read_text().splitlines()]
            counted = sum(int(e["why"].split()[0]) if e["why"][0].isdigit() else 1 for e in lines)
            return lines if counted == n else None

        lines = s.wait(audited, "every refusal counted in the audit trail")
    assert len(lines) < DOOR_BURST + 20  # one by one at first, then summed (at most one a second)
    assert lines[DOOR_BURST]["why"].endswith("more connections refused: access refused: uid "
                                             f"{lines[0]['uid']} (gid {lines[0]['gid']}) may not use this "
                                             "loop (operator.command_uids/gids, observe_uids/gids)")


def test_reconnecting_gets_no_new_request_budget(tmp_path):
    """The budget is the process's: a client that reconnects to get a fresh burst does not."""
    with ServedLoop(tmp_path, rate=0.001, burst=5) as s:
        ok = 0
        for _ in range(10):
            sock = raw(s.path)
            f = sock.makefile("rb")
            sock.sendall(b'{"id": 1, "command": "status"}\n' * 5)
            ok += sum(bool(json.loads(f.readline())["ok"]) for _ in range(5))
            sock.close()
        assert ok == 5


def test_every_table_a_client_can_grow_stays_bounded(tmp_path, monkeypatch):
    """Many processes (distinct pids) connecting, asking, commanding and leaving: the tables end
    empty or at their bounds, whatever was sent."""
    import itertools
    import os

    from pneuctl.operator.server import server as srv
    from pneuctl.operator.server.access import Peer
    from pneuctl.operator.server.server import MAX_PEERS
    from pneuctl.operator.server.status import RECENT

    pids = itertools.count(10_000)
    monkeypatch.setattr(srv, "peer_of", lambda sock: Peer(next(pids), os.geteuid(), os.getegid()))
    with ServedLoop(tmp_path, rate=10000, burst=10000, max_clients=4) as s:
        socks = []
        for i in range(1000):
            c = raw(s.path)
            c.sendall(b'{"id": 1, "command": "status"}\n{"id": 2, "command": "set torque 0.1"}\n{"bad"\n')
            if i % 3:
                c.close()  # at once, its replies unread
            else:
                socks.append(c)  # kept open: a newcomer evicts it
        for c in socks:
            c.close()
        s.wait(lambda: not s.server.clients and not s.server.leaving and not s.server.waiting, "all gone")
        sv = s.server
        assert len(sv.buckets) <= MAX_PEERS and len(sv.doors) <= MAX_PEERS
        assert len(sv.status.recent.events) <= RECENT
        assert len(sv.sel.get_map()) == 2  # the listening socket and the link: no registration left


def test_one_wake_up_accepts_every_connection_waiting(tmp_path):
    """The backlog is drained at once: accepting one connection a wake-up let a flood of them
    keep a commanding user's connect waiting in the kernel's queue."""
    s = ServedLoop(tmp_path, max_clients=32)
    waiting = [raw(s.path) for _ in range(20)]  # queued in the backlog before the server runs
    wakeups = []
    select_ = s.server.sel.select

    def counted(timeout=None):
        ready = select_(timeout)
        wakeups.append(sum(key.data == "listen" for key, _ in ready))
        return ready

    s.server.sel.select = counted
    with s:
        s.wait(lambda: len(s.server.clients) == 20, "all 20 accepted")
        assert sum(wakeups) == 1, wakeups
    for w in waiting:
        w.close()
