"""The client side of the operator socket against a server that sends what no loop sends
(pneuctl/operator/client.py, replies.py, view.py, the CLI's status, watch, estop): every
reply kind it parses, malformed every way (not JSON, not an object, fields missing or of the
wrong type, NaN and infinities, huge numbers and strings, deep nesting, no newline, events
that are not events, replies to other requests without end) gives one line naming what was
wrong and exit 3, never a traceback; odd values a reply may hold (huge finite numbers,
control characters) are shown without breaking the display or the terminal."""

from __future__ import annotations

import json
import socket
import threading

import pytest
from click.testing import CliRunner

from pneuctl.cli import main
from pneuctl.operator.client import Client
from pneuctl.operator.view import Watch, bar, spark

GOOD = {"cycle": 1000, "t": 0.4, "state": "TRACKING", "fault": None, "mode": "impedance", "q": 0.1, "q_d": 0.1,
        "q_d2": 0.1, "tau_ext_hat": 0.0, "tau_d_f": 0.2, "tau_d": 0.05, "rho": 1.0, "tank_energy": 2e-3,
        "tank_lower": 1e-3, "tank_upper": 4e-3, "pid_enabled": False, "stiffness": 0.25, "damping": 0.01,
        "u1": 5.1, "u2": 4.9, "missed": 0, "overruns": 0, "running": True, "latency_p99_us": 30.0,
        "uptime_s": 1.0, "recording": None, "pid": 42, "period_ms": 0.4, "clients": 1,
        "events": [{"t": 0.1, "event": "transition", "from": "INIT", "to": "TRACKING"}]}


class FakeServer:
    """A Unix socket that answers each request line with the next of `replies` (bytes; {id}
    becomes the request's id), in a thread; one connection."""

    def __init__(self, path, replies: list[bytes]):
        self.path = path
        self.replies = list(replies)
        self.listen = socket.socket(socket.AF_UNIX)
        self.listen.bind(str(path))
        self.listen.listen(4)
        self.t = threading.Thread(target=self._serve, daemon=True)
        self.t.start()

    def _serve(self) -> None:
        conn, _ = self.listen.accept()
        f = conn.makefile("rb")
        try:
            for line in f:
                rid = json.loads(line)["id"]
                if not self.replies:
                    break
                conn.sendall(self.replies.pop(0).replace(b"{id}", str(rid).encode()))
        except OSError:
            pass
        finally:
            conn.close()
            self.listen.close()


def status_reply(**change) -> bytes:
    st = dict(GOOD)
    for k, v in change.items():
        if v is DROP:
            del st[k]
        else:
            st[k] = v
    return b'{"id": {id}, "ok": true, "status": ' + json.dumps(st).encode() + b"}\n"


DROP = object()
BAD_STATUS = {
    "not JSON": (b"garbage\n", "not a loop's operator socket (a reply that is not JSON)"),
    "not UTF-8": (b"\xff\xfe{}\n", "a reply that is not JSON"),
    "not an object": (b"[1, 2]\n", "a reply that is not an object"),
    "deep nesting": (b"[" * 200000 + b"\n", "a reply that is not JSON"),
    "no status": (b'{"id": {id}, "ok": true}\n', "a status reply whose status is None; an object expected"),
    "status a number": (b'{"id": {id}, "ok": true, "status": 5}\n', "whose status is 5; an object expected"),
    "a field missing": (status_reply(state=DROP), "status has no 'state' (a string expected)"),
    "a string for a number": (status_reply(q="abc"), "status.q is 'abc'; a finite number or null expected"),
    "null time": (status_reply(t=None), "status.t is None; a finite number expected"),
    "a float cycle": (status_reply(cycle=1.5), "status.cycle is 1.5; an integer expected"),
    "a string flag": (status_reply(pid_enabled="yes"), "status.pid_enabled is 'yes'; true or false expected"),
    "a number state": (status_reply(state=7), "status.state is 7; a string expected"),
    "NaN": (status_reply(q=float("nan")), "status.q is nan; a finite number or null expected"),
    "infinity": (status_reply(uptime_s=float("inf")), "status.uptime_s is inf; a finite number expected"),
    "a huge string": (status_reply(state="x" * 5000), "status.state is 'xxxxxxxx"),
    "events not a list": (status_reply(events={"a": 1}), "status.events is {'a': 1}; a list of at most 100"),
    "too many events": (status_reply(events=[{"event": "x"}] * 1000), "a list of at most 100 objects expected"),
    "an event not an object": (status_reply(events=[3]), "status.events[0] is 3; an object expected"),
    "an event's time a string": (status_reply(events=[{"t": "x", "event": "e"}]), "status.events[0].t is 'x'"),
    "an event without a kind": (status_reply(events=[{"t": 1.0}]), "status.events[0].event is None"),
    "a refusal not a string": (b'{"id": {id}, "ok": false, "error": {"a": 1}}\n', "a refusal whose error is"),
    "ok a string": (b'{"id": {id}, "ok": "true", "status": {}}\n', "a refusal whose error is None"),
    "a connection refusal not a string": (b'{"id": null, "ok": false, "error": 7}\n', "a refusal whose error is 7"),
    "no newline, too long": (b"{" + b"x" * (1 << 21), "a reply longer than 1048576 bytes"),
    "replies to others only": (b'{"id": "other", "ok": true}\n' * 1001, "1000 replies to other requests"),
}


def one_line(r, code: int, needle: str) -> str:
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert r.exit_code == code, r.output
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.output, (needle, r.stderr)
    assert "\x1b" not in r.output
    return lines[0]


@pytest.mark.parametrize("case", list(BAD_STATUS))
def test_a_malformed_status_reply_is_one_line_for_status_and_watch(tmp_path, case):
    reply, needle = BAD_STATUS[case]
    for cmd in ("status", "watch"):
        path = tmp_path / f"{cmd}.sock"
        replies = [reply] if cmd == "status" else [status_reply(), reply]  # watch: a good frame first
        FakeServer(path, replies)
        r = CliRunner().invoke(main, [cmd, "--socket", str(path)])
        one_line(r, 3, needle)


BAD_COMMAND = {
    "no ok": (b'{"id": {id}, "cycle": 1, "message": "x"}\n', "the reply has no 'ok' (true or false expected)"),
    "a string cycle": (b'{"id": {id}, "ok": true, "cycle": "x", "message": "m"}\n', "the reply.cycle is 'x'"),
    "no message": (b'{"id": {id}, "ok": true, "cycle": 3}\n', "the reply's message is None; a string expected"),
    "an error not a string": (b'{"id": {id}, "ok": false, "cycle": null, "error": [1]}\n', "the reply's error is [1]"),
    "not JSON": (b"{\n", "a reply that is not JSON"),
}


@pytest.mark.parametrize("case", list(BAD_COMMAND))
def test_a_malformed_command_reply_is_one_line(tmp_path, case):
    reply, needle = BAD_COMMAND[case]
    FakeServer(tmp_path / "c.sock", [reply])
    one_line(CliRunner().invoke(main, ["estop", "--socket", str(tmp_path / "c.sock")]), 3, needle)


def test_odd_but_valid_values_are_shown_and_control_characters_escaped(tmp_path):
    odd = status_reply(q=1e308, q_d=-1e308, tau_d_f=1e308, tau_ext_hat=-1e308, tank_energy=1e308,
                       tank_lower=1e-300, tank_upper=1e-300, cycle=10 ** 30, fault="\x1b[2Jcleared?\nsecond line",
                       events=[{"t": 1e308, "event": "x\x07", "detail": "\x1b]0;title\x07"}])
    FakeServer(tmp_path / "s.sock", [odd])
    r = CliRunner().invoke(main, ["status", "--socket", str(tmp_path / "s.sock")])
    assert r.exit_code == 0 and r.exception is None, r.output
    assert "\x1b" not in r.output and "\x07" not in r.output and "\\x1b[2Jcleared?\\nsecond line" in r.output
    assert len(r.output.splitlines()) == 10  # 8 status lines, "events", one event: none split
    # watch draws them too (the traces and the tank bar of values that overflow a span)
    FakeServer(tmp_path / "w.sock", [odd, odd])
    w = Watch(str(tmp_path / "w.sock"))
    from rich.console import Console

    con = Console(file=open(tmp_path / "screen", "w"), width=130, force_terminal=False)
    with Client.connect(tmp_path / "w.sock") as c:
        w.run(c, frames=2, console=con, sleep=lambda s: None)
    con.file.close()
    assert "\x1b[2J" not in (tmp_path / "screen").read_text()
    assert spark([1e308, -1e308, float("nan")], -1e308, 1e308) and bar(1e308, 1e-300, 1e-300)[0] == "█" * 30


def test_what_socket_names_is_said_in_one_line(tmp_path):
    """--socket naming a file that is no socket, a FIFO, a device, a path with control
    characters or too long for a Unix socket: one line each, naming what it is (a connect to a
    non-socket says only "refused", which read as a stale socket)."""
    import os

    (tmp_path / "file").write_text("x")
    os.mkfifo(tmp_path / "fifo")
    cases = {str(tmp_path / "file"): "file: a regular file, not a loop's operator socket",
             str(tmp_path / "fifo"): "fifo: a named pipe (FIFO), not a loop's operator socket",
             "/dev/zero": "/dev/zero: a character device, not a loop's operator socket",
             str(tmp_path / "a\x1b[2Jb"): "a\\x1b[2Jb (no socket there)",
             "x" * 200: "x" * 100 + "...: cannot connect (AF_UNIX path too long)"}
    for path, needle in cases.items():
        for cmd in ("status", "estop", "watch"):
            one_line(CliRunner().invoke(main, [cmd, "--socket", path]), 3, needle)
