"""The operator server's own bounds (pneuctl/operator/server/server.py), in this process against
a fake loop's end of the link (tests/operator_server.py): a commanding user's estop and stop
get through a table full of observers, slow ones included; every structure a client can make
grow stays bounded; raw traffic of every bad kind gets one line each and never reaches the
loop. Counts and contents only, no times."""

from __future__ import annotations

import json
import socket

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
