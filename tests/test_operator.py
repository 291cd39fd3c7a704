"""The operator interface on a running real-time SIL loop (`pneuctl run` as a subprocess),
driven through its Unix socket by the client and the CLI: set torque changes the true
contact torque, set impedance the measured stiffness; estop puts the safe voltages on the
valves in the cycle that took it and latches; reset clears only when the cause is gone;
out-of-range values are refused and change nothing; thousands of random and malformed
messages leave the loop running, every one answered (or, for an over-long line, dropped
with the connection); an observe-only peer cannot command and a uid that is not allowed is
refused (with real second uids when the tests run as root, and through the credential check's
function always); a second loop on the same socket refuses to start; the audit trail holds
every command. Counts, values and states only: no wall-clock bound is asserted (waits have
generous timeouts, because these VMs stall at random).

Each test holds in any order: the tests that share the contact loop first bring it back to
how it started (`contact`); a test that needs what a command cannot restore (the energy
tank's budget) or that ends its loop has a loop of its own."""

from __future__ import annotations

import json
import os
import random
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from hal.configfile import ConfigError
from pneuctl.config import OperatorConfig, load_config
from pneuctl.operator.client import Client, Unreachable
from pneuctl.operator.endpoint import claim
from pneuctl.operator.server.access import COMMAND, OBSERVE, Peer, access_level
from pneuctl.recording.events import read_events
from pneuctl.recording.telemetry import load

REPO = Path(__file__).resolve().parent.parent
PNEUCTL = str(Path(sys.executable).with_name("pneuctl"))
SIL = REPO / "config" / "sil.yaml"
Ts = 4.0e-4
NOBODY, NOGROUP, STRANGER = 65534, 65534, 65533
SYSTEM_PY = shutil.which("python3", path="/usr/bin:/bin")  # a python another uid can run (stdlib only)
WAIT = 120.0  # s: generous, the host stalls at times (a loop took 56 s to start beside two other test runs)


class Loop:
    """`pneuctl run` in a subprocess with its socket in a directory other uids may traverse."""

    def __init__(self, name: str, extra: str, base: Path | None = None, rec: str = "rec"):
        self.base = base or Path(tempfile.mkdtemp(prefix="pneuctl-op-"))
        os.chmod(self.base, 0o711)  # others may pass through to the socket's own (private) directory
        self.sock = self.base / "s" / f"{name}.sock"
        self.rec = self.base / rec
        self.cfg = self.base / f"{name}.yaml"
        # no spin before the deadlines: the SCHED_FIFO loops of two test runs at once (this file
        # runs two at a time), each spinning half of every period, left the rest of a 2-vCPU host
        # only what the kernel's RT throttling spares, and a server process took minutes to start
        self.cfg.write_text(f"extends: {SIL}\nname: {name}\nloop: {{realtime: {{spin_time: 0}}}}\n"
                            f"operator: {{socket: {self.sock}, group: {NOGROUP}, observe_uids: [{NOBODY}], "
                            f"rate: 10000, burst: 10000}}\n" + extra)
        self.out, self.err = open(self.base / f"{rec}.stdout", "w+"), open(self.base / f"{rec}.stderr", "w+")
        self.proc = subprocess.Popen([PNEUCTL, "run", "--config", str(self.cfg), "--record", str(self.rec)],
                                     cwd=REPO, stdout=self.out, stderr=self.err, text=True)
        self.sent: list[tuple[str, dict]] = []  # (command, reply) of every command sent through `send`
        self.changed_damping = False  # a damping given in N m s/rad replaces the config's ratio for good
        end = time.monotonic() + WAIT
        while True:
            try:
                self.client = Client.connect(self.sock, timeout=WAIT)  # a starved host answers late, not never
                break
            except Unreachable:
                if self.proc.poll() is not None or time.monotonic() > end:
                    if self.proc.poll() is None:
                        self.proc.kill()  # it never answered: not left running behind the failure
                    self.proc.wait()
                    raise RuntimeError(f"the loop did not start: {self.output()}") from None
                time.sleep(0.1)

    def send(self, command: str) -> dict:
        r = self.client.request(command)
        self.sent.append((command, r))
        if r.get("ok") and "--damping" in command:
            self.changed_damping = True
        return r

    def status(self) -> dict:
        return self.client.request("status", events=False)["status"]

    def wait(self, pred, what: str) -> dict:
        end = time.monotonic() + WAIT
        while True:
            st = self.status()
            if pred(st):
                return st
            assert time.monotonic() < end, f"timed out waiting for {what}: {st}"
            time.sleep(0.05)

    def wait_cycle(self, k: int) -> dict:
        return self.wait(lambda st: st["cycle"] >= k, f"cycle {k}")

    def rows(self, k0: int, k1: int) -> dict:
        """Telemetry rows of cycles [k0, k1), once the recording holds them."""
        self.wait_cycle(k1 + 500)  # the recorder writes every 50 ms
        end = time.monotonic() + WAIT
        while True:
            tel = load(self.rec)
            k = np.round(tel["t"] / Ts).astype(np.int64)
            if len(k) and k[-1] >= k1:
                sel = (k >= k0) & (k < k1)
                return {name: tel[name][sel] for name in ("t", "q_true", "q_d2", "q_d", "tau_contact", "tau_d_f",
                                                           "k_imp", "u1", "u2", "state", "fault")} | {"k": k[sel]}
            assert time.monotonic() < end
            time.sleep(0.1)

    def stop(self) -> tuple[int, str, str]:
        if self.proc.poll() is None:
            try:
                self.send("stop")
            except Unreachable:
                pass
        try:
            self.proc.wait(timeout=WAIT)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()
        self.client.close()
        return (self.proc.returncode, *self.output())

    def output(self) -> tuple[str, str]:
        self.out.seek(0)
        self.err.seek(0)
        return self.out.read(), self.err.read()

    def cleanup(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.out.close()
        self.err.close()
        shutil.rmtree(self.base, ignore_errors=True)


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([PNEUCTL, *args], cwd=REPO, capture_output=True, text=True, timeout=WAIT)


CONTACT = """
sil: {contact: {enabled: true}}
setpoints: {position: -0.8, torque: 0.2}
supervisor: {mode: impedance}
watchdog: {on_fault: hold, late_max: 5.0, late_cycles: 25000}   # host stalls are no fault here
"""


LENIENT = "watchdog: {late_max: 5.0, late_cycles: 25000}\n"  # host stalls are no fault here


@pytest.fixture
def new_loop():
    """Loop(name, extra) for this test alone, killed and removed after it."""
    loops: list[Loop] = []

    def start(name: str, extra: str, **kw) -> Loop:
        loops.append(Loop(name, extra, **kw))
        return loops[-1]

    yield start
    for lp in loops:
        lp.cleanup()


@pytest.fixture(scope="module")
def shared_contact_loop():
    lp = Loop("contact", CONTACT)
    try:
        yield lp
    finally:
        lp.cleanup()


def back_to_start(lp: Loop) -> dict:
    """Undo what an earlier test left on a shared loop: the fault latched, the mode, the
    set points and the impedance back to the config's, then tracking again with 0.5 s to
    settle after the last change. The status then."""
    assert lp.proc.poll() is None, lp.output()
    cfg = load_config(lp.cfg)
    imp = cfg.controller.impedance
    assert imp.damping_ratio is not None  # restored as a ratio, so a later stiffness alone recomputes it
    st = lp.status()
    wanted = []
    if st["fault"] is not None:
        wanted.append("reset")
    if st["mode"] != cfg.supervisor.mode:
        wanted.append(f"mode {cfg.supervisor.mode}")
    if st["tau_d_f"] != cfg.setpoints.torque:
        wanted.append(f"set torque {cfg.setpoints.torque!r}")
    if st["stiffness"] != imp.stiffness or lp.changed_damping:
        wanted.append(f"set impedance --stiffness {imp.stiffness!r} --damping-ratio {imp.damping_ratio!r}")
    if st["q_d2"] != cfg.setpoints.position:
        wanted.append(f"set position {cfg.setpoints.position!r}")
    settled = 2500  # a fresh loop's change is its start: the link moving onto the contact
    for text in wanted:
        r = lp.send(text)
        assert r["ok"], (text, r)
        settled = max(settled, r["cycle"] + 1250)
    lp.changed_damping = False
    st = lp.wait(lambda st: st["fault"] is None and st["state"] == "TRACKING" and st["cycle"] >= settled,
                 "the loop back at its start")
    assert (st["mode"], st["tau_d_f"], st["stiffness"], st["q_d2"]) == (
        cfg.supervisor.mode, cfg.setpoints.torque, imp.stiffness, cfg.setpoints.position), st
    return st


@pytest.fixture
def contact_loop(shared_contact_loop):
    """A loop pressing the link onto the environment's contact (q_d2 = -0.8 rad, the contact
    at -0.57 deg) in pure impedance, at the config's set points, tracking; one loop for the
    module, brought back there before each test."""
    back_to_start(shared_contact_loop)
    return shared_contact_loop


def window(lp: Loop, cycle: int):
    """Rows 0.5 .. 0.9 s after `cycle` (settled)."""
    return lp.rows(cycle + 1250, cycle + 2250)


def test_set_impedance_changes_the_measured_stiffness(contact_loop):
    """Pure impedance against a stiff contact: the contact torque balances k_imp (q - q_d2)
    (gravity is compensated), so tau_contact / (q - q_d2) measures the stiffness."""
    lp = contact_loop
    st = lp.status()
    assert st["state"] == "TRACKING" and st["mode"] == "impedance", st

    def measured(rows):
        return float(np.mean(rows["tau_contact"]) / np.mean(rows["q_true"] - rows["q_d2"]))

    before = window(lp, st["cycle"])
    assert measured(before) == pytest.approx(0.25, rel=0.05)
    r = lp.send("set impedance --stiffness 0.4")
    assert r["ok"] and r["message"].startswith("stiffness 0.4 N m/rad"), r
    after = window(lp, r["cycle"])
    assert np.all(after["k_imp"] == 0.4)
    assert measured(after) == pytest.approx(0.4, rel=0.05)
    assert np.mean(after["tau_contact"]) > 1.4 * np.mean(before["tau_contact"])


def settled_torque(lp: Loop, cycle: int) -> float:
    """The true contact torque 0.3 .. 1.1 s after `cycle`: the median of its 0.1 s means, so a
    host stall that shakes the force loop for a moment (these VMs do that) does not decide it."""
    rows = lp.rows(cycle + 750, cycle + 2750)
    means = [float(np.mean(rows["tau_contact"][i:i + 250])) for i in range(0, len(rows["k"]) - 249, 250)]
    assert len(means) >= 6, len(means)
    return float(np.median(means))


def test_set_torque_changes_the_true_contact_torque(new_loop):
    """In the unified mode the contact is recognised and the PID takes the true contact torque
    to tau_d_f; `set torque` moves it to the new value. Holding a torque drains the energy
    tank (about 2 mJ/s at 0.35 N m in SIL: the README's tank budget; the windows are short)
    and no command refills it, so this test has a loop of its own, not what earlier tests left
    of a shared loop's tank."""
    lp = new_loop("torque", CONTACT)
    lp.wait(lambda st: st["state"] == "TRACKING" and st["cycle"] >= 2500, "the link on the contact")
    assert lp.status()["mode"] == "impedance"
    r = lp.send("mode unified")
    assert r["ok"], r
    lp.wait(lambda st: st["state"] == "CONTACT" and st["pid_enabled"], "contact recognition")
    assert settled_torque(lp, lp.status()["cycle"]) == pytest.approx(0.2, abs=0.02)  # the config's tau_d_f
    r = lp.send("set torque 0.35")
    assert r["ok"] and r["message"] == "desired contact torque 0.35 N m", r
    assert np.all(lp.rows(r["cycle"], r["cycle"] + 2750)["tau_d_f"] == 0.35)
    assert settled_torque(lp, r["cycle"]) == pytest.approx(0.35, abs=0.02)


def test_out_of_range_values_are_refused_and_change_nothing(contact_loop):
    lp = contact_loop
    before = lp.status()
    bad = {"set torque 0.9": "torque: must be in [-0.522, 0.522] N m, +-tau_max (got 0.9)",
           "set impedance --stiffness 1e6": "stiffness: must be in [0, 2.75] N m/rad (got 1e+06)",
           "set torque 0.3 --sine 0.3,2": "torque: |offset| + amplitude must be in [0, 0.522] N m",
           "set impedance --damping-ratio 9": "damping-ratio: must be in [0, 2] (got 9",
           "set position 2": "position: must be in [-1.177, 1.177] rad",
           "set trajectory --to 0.5 --duration 0.01": "trajectory: the move from -0.8 to 0.5 rad in 0.01 s peaks at"}
    for text, msg in bad.items():
        r = lp.send(text)
        assert not r["ok"] and r["error"].startswith(msg), (text, r)
        assert "\n" not in r["error"]
    # the trajectory one is the loop's check (it needs the current q_d2): it has a cycle
    assert lp.sent[-1][1]["cycle"] is not None
    # the CLI: exit 1 with the loop's reason, one line
    p = cli("set", "torque", "-0.9", "--socket", str(lp.sock))
    assert p.returncode == 1 and p.stderr == "refused: torque: must be in [-0.522, 0.522] N m, +-tau_max " \
                                             "(got -0.9)\n", p
    after = lp.status()
    for key in ("tau_d_f", "stiffness", "damping", "q_d2", "mode", "state", "fault"):
        assert after[key] == before[key], key
    rows = lp.rows(before["cycle"], after["cycle"])
    assert np.all(rows["tau_d_f"] == before["tau_d_f"]) and np.all(rows["q_d2"] == before["q_d2"])
    assert np.all(rows["k_imp"] == before["stiffness"])


def _fuzz_lines(rng: random.Random, n: int) -> list[bytes]:
    """Random and malformed requests that change nothing when refused (no valid stop, estop,
    reset, mode or set point among them), and status queries."""
    words = ["set", "torque", "impedance", "trajectory", "position", "--stiffness", "--damping", "--damping-ratio",
             "--q-d", "--to", "--duration", "--sine", "--step", "mode", "fast", "nan", "inf", "-inf", "1e400",
             "0.1,", ",", "'", '"', "\\", "stop now", "estop 1", "reset x", "status status", "ðŸ¦€", "\x00", "9" * 300]
    out = []
    for i in range(n):
        kind = rng.randrange(9)
        if kind == 0:
            line = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200))).replace(b"\n", b"")
        elif kind == 1:
            line = rng.choice([b"{", b"[]", b"null", b"42", b'"status"', b"{}", b'{"id": 1}', b'{"command": 7}',
                               b'{"id": [], "command": "status"}', b'{"id": true, "command": "x"}', b"[" * 3000])
        elif kind == 2:
            line = json.dumps({"id": f"fz-{i}", "command": rng.choice(["status"])}).encode()
        elif kind == 3:  # values outside the limits
            text = rng.choice([f"set torque {rng.uniform(0.53, 1e6):g}", f"set position {rng.uniform(1.2, 50):g}",
                               f"set impedance --stiffness {rng.uniform(2.8, 1e9):g}",
                               f"set torque 0.1 --sine {rng.uniform(0.5, 2):g},{rng.uniform(0.1, 5):g}",
                               f"set trajectory --to {rng.uniform(1.2, 9):g} --duration 1"])
            line = json.dumps({"id": f"fz-{i}", "command": text}).encode()
        else:  # word salad
            text = " ".join(rng.choice(words) for _ in range(rng.randrange(0, 8)))
            if text.strip() in ("stop", "estop", "reset", "status") or text.startswith("mode "):
                text = "x " + text
            line = json.dumps({"id": f"fz-{i}", "command": text, "pad": "y" * rng.randrange(50)}).encode()
        out.append(line + b"\n")
    return out


def fuzz(lp: Loop, n: int) -> list[dict]:
    """Sends n random and malformed requests on one connection, pipelined 50 at a time, then a
    line longer than the limit, which must be refused without being read whole and close the
    connection; returns the replies to the n."""
    lines = _fuzz_lines(random.Random(10), n)
    s = socket.socket(socket.AF_UNIX)
    s.connect(str(lp.sock))
    s.settimeout(WAIT)
    f = s.makefile("rb")
    replies = []
    for i in range(0, len(lines), 50):
        batch = lines[i:i + 50]
        s.sendall(b"".join(batch))
        for _ in batch:
            replies.append(json.loads(f.readline()))
    s.sendall(b'{"command": "' + b"z" * 100_000)
    long = json.loads(f.readline())
    assert long == {"id": None, "ok": False, "error": "request: longer than 4096 bytes (got 4097+); connection "
                                                      "closed"}
    try:  # closed: an end of file, or a reset (the kernel resets a socket closed with unread data)
        assert f.readline() == b""
    except ConnectionResetError:
        pass
    s.close()
    assert len(replies) == len(lines)
    return replies


def test_thousands_of_random_and_malformed_messages_are_answered_and_the_loop_keeps_running(contact_loop):
    lp = contact_loop
    st0 = lp.status()
    replies = fuzz(lp, 3000)
    statuses = [r for r in replies if r.get("ok")]
    assert all("status" in r for r in statuses) and len(statuses) > 200
    refused = [r for r in replies if not r.get("ok")]
    assert all(isinstance(r["error"], str) and "\n" not in r["error"] and len(r["error"]) < 400 for r in refused)
    st1 = lp.status()
    for key in ("tau_d_f", "stiffness", "q_d2", "mode", "state", "fault"):
        assert st1[key] == st0[key], key
    assert st1["cycle"] > st0["cycle"] and lp.proc.poll() is None


OTHER_UIDS = os.geteuid() == 0 and SYSTEM_PY is not None  # clients of other uids can be run here
AS_USER = ("import json, socket, sys\n"
           "s = socket.socket(socket.AF_UNIX); s.connect(sys.argv[1]); f = s.makefile('rwb')\n"
           "for i, c in enumerate(sys.argv[2:]):\n"
           "    try:\n"
           "        f.write((json.dumps({'id': i, 'command': c}) + '\\n').encode()); f.flush()\n"
           "    except BrokenPipeError:\n"
           "        pass  # a refused peer: the loop answered at the door and closed\n"
           "    line = f.readline().decode().strip()\n"
           "    print(line)\n"
           "    if not line: break\n")


def as_user(lp: Loop, uid: int, *cmds: str) -> list[dict]:
    """The replies to `cmds` sent by a client running as `uid` (group 65534, no other groups)."""
    p = subprocess.run([SYSTEM_PY or "python3", "-c", AS_USER, str(lp.sock), *cmds], user=uid, group=NOGROUP,
                       extra_groups=[], capture_output=True, text=True, timeout=WAIT, cwd="/")
    assert p.returncode == 0, p.stderr
    return [json.loads(x) for x in p.stdout.splitlines() if x]


def test_observe_only_and_unknown_uids(contact_loop):
    """Credentials from the kernel (SO_PEERCRED): uid 65534 may observe (status) but not
    command; uid 65533 is refused at the door. The function decides the same on its own."""
    op = OperatorConfig(observe_uids=[NOBODY], command_gids=[4242])
    assert access_level(Peer(1, os.geteuid(), 0), op) == COMMAND  # the loop's own user
    assert access_level(Peer(1, NOBODY, NOGROUP), op) == OBSERVE
    assert access_level(Peer(1, STRANGER, NOGROUP), op) is None
    assert access_level(Peer(1, STRANGER, NOGROUP, (4242,)), op) == COMMAND  # a supplementary group
    assert access_level(Peer(1, STRANGER, 100), OperatorConfig(observe_gids=[100])) == OBSERVE
    if not OTHER_UIDS:
        pytest.skip("needs root (to run a client as another uid) and a system python3")
    lp = contact_loop
    st = lp.status()
    obs = as_user(lp, NOBODY, "status", "set torque 0.1", "estop")
    assert obs[0]["ok"] and obs[0]["status"]["state"] == st["state"]
    assert obs[1] == {"id": 1, "ok": False, "cycle": None, "error": "access refused: uid 65534 may only observe "
                      "(status, watch); set needs the command level (operator.command_uids/gids)"}
    assert not obs[2]["ok"] and obs[2]["error"].startswith("access refused: uid 65534 may only observe")
    stranger = as_user(lp, STRANGER, "status")
    assert stranger == [{"id": None, "ok": False, "error": "access refused: uid 65533 (gid 65534) may not use this "
                         "loop (operator.command_uids/gids, observe_uids/gids)"}]
    after = lp.status()
    assert after["fault"] is None and after["tau_d_f"] == st["tau_d_f"]  # nothing changed


def test_a_second_loop_on_the_same_socket_refuses_to_start(contact_loop):
    lp = contact_loop
    p = subprocess.run([PNEUCTL, "run", "--config", str(lp.cfg), "--duration", "1"], cwd=REPO,
                       capture_output=True, text=True, timeout=WAIT)
    assert p.returncode == 2 and p.stderr == (f"{lp.sock}: another loop (pid {lp.proc.pid}) holds this operator "
                                              f"socket; this one does not start (stop that one, or give this config "
                                              f"another operator.socket or name)\n"), p
    assert lp.status()["cycle"] > 0 and lp.proc.poll() is None  # the first one goes on, socket and all


def test_uptime_counts_from_the_loops_start(contact_loop):
    # the paced clock reaches cycle k no earlier than k periods after the first one, so the
    # loop's time t is a lower bound of the wall time since pneuctl run started
    st = contact_loop.status()
    assert st["t"] > 0 and st["uptime_s"] >= st["t"], st


def test_watch_draws_the_loop_in_a_terminal_and_quitting_changes_nothing(contact_loop):
    """`pneuctl watch` in a pseudo-terminal: it draws the panel (state, angle, torque traces,
    the tank bar, the loop's statistics, the last events), Ctrl-C ends it with status 0, and the
    loop goes on as it was (watch only sends status)."""
    import pty

    lp = contact_loop
    before = lp.status()
    pid, fd = pty.fork()
    if pid == 0:  # the child: watch on the pty
        os.environ.update({"COLUMNS": "130", "LINES": "30", "TERM": "xterm"})
        # Ctrl-C as at a terminal, also when the tests were started in the background (a shell
        # starts `pytest &` with SIGINT ignored, and watch would inherit that)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.execv(PNEUCTL, [PNEUCTL, "watch", "--socket", str(lp.sock)])
    screen = bytearray()

    def read_while(more) -> bool:
        """Reads the terminal while more() and for at most WAIT s; False once watch closed it."""
        end = time.monotonic() + WAIT
        while more() and time.monotonic() < end:
            if not select.select([fd], [], [], max(0.0, end - time.monotonic()))[0]:
                continue
            try:
                chunk = os.read(fd, 65536)
            except OSError:  # EIO: the other side is closed
                return False
            if not chunk:
                return False
            screen.extend(chunk)
        return True

    try:
        read_while(lambda: screen.count(b"pneuctl watch") < 5)  # a few frames
        os.kill(pid, signal.SIGINT)
        assert not read_while(lambda: True), "watch did not end on Ctrl-C: " + screen[-2000:].decode(errors="replace")
    except BaseException:
        os.kill(pid, signal.SIGKILL)
        raise
    finally:
        _, status = os.waitpid(pid, 0)
        os.close(fd)
    text = screen.decode(errors="replace")
    assert os.waitstatus_to_exitcode(status) == 0, text[-2000:]
    for word in ("pneuctl watch", "state", before["state"], f"mode {before['mode']}",
                 f"PID {'on' if before['pid_enabled'] else 'off'}", "angle", "desired", "estimated", "tank",
                 "lower 1.000, upper 4.000 mJ", "rho", "wake latency p99", "events", "Ctrl-C quits"):
        assert word in text, word
    assert "▁" in text or "█" in text  # the traces and the bar
    after = lp.status()
    for key in ("tau_d_f", "stiffness", "q_d2", "mode", "state", "fault"):
        assert after[key] == before[key], key
    assert after["cycle"] > before["cycle"]


def test_the_audit_trail_holds_every_command(new_loop):
    """A loop of its own gets accepted and refused commands from the client, the fuzz, a CLI
    and (as root) clients of other uids, and is stopped by `pneuctl stop` (the CLI); then
    events.jsonl holds one command event per command sent (accepted or refused, with uid, pid,
    result and cycle), the fuzz included."""
    lp = new_loop("audit", LENIENT)
    lp.wait_cycle(100)
    sent = {"set torque 0.3": True, "set impedance --stiffness 0.4": True, "set torque 0.9": False,
            "mode impedance": True, "set position 2": False}
    for text, ok in sent.items():
        assert lp.send(text)["ok"] == ok, (text, lp.sent[-1])
    replies = fuzz(lp, 3000)
    ids = [r["id"] for r in replies if "status" not in r]
    n_fz, n_none, n_one = sum(1 for i in ids if isinstance(i, str)), ids.count(None), ids.count(1)
    assert cli("set", "torque", "-0.9", "--socket", str(lp.sock)).returncode == 1
    if OTHER_UIDS:
        as_user(lp, NOBODY, "status", "set torque 0.1", "estop")
        as_user(lp, STRANGER, "status")
    p = cli("stop", "--config", str(lp.cfg))
    assert p.returncode == 0 and p.stdout.startswith("ok (cycle "), p
    rc, out, err = lp.stop()
    assert rc == 0 and "stopped by  stop command" in out and "Traceback" not in err, (rc, out, err)
    events = read_events(lp.rec / "events.jsonl")
    cmds = [e for e in events if e["event"] == "command"]
    me = os.getpid()
    mine = [e for e in cmds if e.get("pid") == me]
    for text, reply in lp.sent:
        if text == "stop":
            continue
        match = [e for e in mine if e["command"] == text and e["request_id"] == reply["id"]]
        assert len(match) == 1, (text, reply, match)
        e = match[0]
        assert e["accepted"] == reply["ok"] and e["uid"] == os.geteuid() and e["gid"] == os.getegid()
        assert e["message"] == reply.get("message", reply.get("error"))
        if reply["cycle"] is not None:
            assert e["cycle"] == reply["cycle"]
    # refused fuzz requests by their id: "fz-N", none, 1 ({"id": 1})
    fz = [e for e in mine if isinstance(e.get("request_id"), str) and e["request_id"].startswith("fz-")]
    no_id = [e for e in mine if e.get("request_id") is None]
    one = [e for e in mine if e["command"] == '{"id": 1}']
    assert (len(fz), len(no_id), len(one)) == (n_fz, n_none, n_one) and n_fz > 1000 and n_none > 300
    assert all(not e["accepted"] for e in fz + no_id + one)
    cli_cmds = [e for e in cmds if e.get("pid") not in (me, None) and e.get("uid") == os.geteuid()]
    assert [(e["command"], e["accepted"]) for e in cli_cmds] == [("set torque -0.9", False), ("stop", True)]
    refused = [e for e in events if e["event"] == "operator refused"]
    assert any("longer than 4096 bytes" in e["why"] for e in refused)
    if OTHER_UIDS:
        assert any(e["uid"] == STRANGER and e["why"].startswith("access refused") for e in refused)
        assert [e["command"] for e in cmds if e.get("uid") == NOBODY] == ["set torque 0.1", "estop"]
    assert not any(e["event"] == "fault" for e in events)  # the observer's estop never reached the loop


# --- reset on a loop with a scheduled sensor fault; estop ------------------------------------

# The safe voltages let the link sag (0.2 -> -0.6 rad in 4 s): the contact below it catches it,
# or it would sag out of its soft limits, a cause of its own that a late reset would meet.
_HOLD = "setpoints: {position: 0.2}\nwatchdog: {on_fault: hold, late_max: 5.0, late_cycles: 25000}\n"
HOLD = _HOLD + "sil: {contact: {enabled: true}}\n"
FAULTY = _HOLD + "sil: {contact: {enabled: true}, faults: [{at: 2.0, kind: drop, channel: x1, duration: 4.0}]}\n"


def test_reset_clears_only_when_the_cause_is_gone(new_loop):
    lp = new_loop("faulty", FAULTY)
    st = lp.wait(lambda st: st["t"] >= 2.3, "the dead encoder")
    assert st["state"] == "FAULT" and "encoder" in st["fault"], st
    # through the client, which answers within the 4 s the encoder is dead (a CLI's start-up
    # on a busy host took as long)
    r = lp.send("reset")
    assert not r["ok"] and r["error"].startswith("reset refused: the cause is still present ("), r
    assert "encoder" in r["error"] and lp.status()["fault"] == st["fault"]
    lp.wait(lambda st: st["t"] >= 6.2, "the encoder back")
    p = cli("reset", "--socket", str(lp.sock))
    assert p.returncode == 0 and p.stdout.startswith("ok (cycle ") and "reset: fault cleared" in p.stdout, p
    st = lp.wait(lambda st: st["fault"] is None, "the fault cleared")
    assert st["state"] in ("REALIGN", "TRACKING")


def test_estop_puts_the_safe_voltages_on_the_valves_in_its_cycle_and_latches(new_loop):
    lp = new_loop("estop", HOLD)
    lp.wait(lambda st: st["state"] == "TRACKING" and st["cycle"] >= 1250, "tracking, on the way to q_d2")
    r = lp.send("estop")
    assert r["ok"] and r["message"] == "estop: safe voltages from this cycle, latched until a reset", r
    k = r["cycle"]
    st = lp.wait_cycle(k + 2500)  # 1 s later: still latched
    assert st["state"] == "FAULT" and st["fault"].startswith("estop (operator uid")
    rows = lp.rows(k - 50, k + 2500)
    before, during = rows["k"] < k, rows["k"] >= k
    assert np.all(rows["state"][before] != 9) and not np.all(rows["u1"][before] == 5.0)
    assert rows["k"][during][0] == k  # the cycle that took it ...
    assert np.all(rows["u1"][during] == 5.0) and np.all(rows["u2"][during] == 5.0)  # ... and every one after
    assert np.all(rows["state"][during] == 9) and np.all(rows["fault"][during] == 1)
    p = cli("reset", "--socket", str(lp.sock))
    assert p.returncode == 0 and "reset: fault cleared" in p.stdout, p
    st = lp.wait(lambda st: st["fault"] is None, "the estop cleared")
    rc, out, err = lp.stop()
    assert rc == 3 and "estop (operator uid" in out, (rc, out, err)  # exit 3: a fault (the estop) occurred
    events = read_events(lp.rec / "events.jsonl")
    faults = [e["cause"] for e in events if e["event"] == "fault"]
    assert len(faults) == 1 and faults[0].startswith("estop (operator uid")


def test_a_killed_loop_leaves_a_stale_socket_that_the_next_loop_replaces(new_loop):
    """kill -9 of `pneuctl run`: its server process sees the link close and exits (the socket
    stops answering), the lock dies with the process; the next loop replaces the stale socket."""
    first = new_loop("killed", LENIENT)
    first.wait_cycle(100)
    first.proc.send_signal(signal.SIGKILL)
    first.proc.wait()
    end = time.monotonic() + WAIT
    while True:  # the server process noticed (EOF on the link) and is gone
        s = socket.socket(socket.AF_UNIX)
        try:
            s.connect(str(first.sock))
            s.close()
            assert time.monotonic() < end, "the server process outlived its loop"
            time.sleep(0.05)
        except ConnectionRefusedError:
            break
    assert first.sock.exists()  # stale
    second = new_loop("killed", LENIENT, base=first.base, rec="rec2")
    assert second.status()["cycle"] >= 0
    rc, out, err = second.stop()
    assert rc == 0, (out, err)
    ev = [e for e in read_events(second.rec / "events.jsonl") if e["event"] == "operator socket"]
    assert [e["detail"] for e in ev] == [f"replaced a stale socket at {first.sock} (its loop is gone)"]


# --- the socket's claim, in-process -----------------------------------------------------------


def test_claim_replaces_a_stale_socket_and_refuses_a_live_one(tmp_path):
    path = tmp_path / "s" / "x.sock"
    path.parent.mkdir(mode=0o700)
    dead = socket.socket(socket.AF_UNIX)
    dead.bind(str(path))
    dead.close()  # a stale socket: the file stays, nobody listens
    c = claim(path)
    try:
        assert c.replaced_stale and (path.stat().st_mode & 0o777) == 0o600
        assert (path.parent.stat().st_mode & 0o777) == 0o700
        with pytest.raises(ConfigError, match=rf"another loop \(pid {os.getpid()}\) holds this operator socket"):
            claim(path)
    finally:
        c.release()
    assert not path.exists()
    live = socket.socket(socket.AF_UNIX)  # listening, but holding no lock: not a loop of ours
    live.bind(str(path))
    live.listen(1)
    try:
        with pytest.raises(ConfigError, match="a process is listening on this socket"):
            claim(path)
    finally:
        live.close()
    path.unlink()
    path.write_text("not a socket")
    with pytest.raises(ConfigError, match="exists and is not a socket; not replaced"):
        claim(path)


def test_claim_refuses_a_directory_others_may_write(tmp_path):
    d = tmp_path / "open"
    d.mkdir()
    os.chmod(d, 0o777)
    with pytest.raises(ConfigError, match=r"others may write into it \(mode 0777\)"):
        claim(d / "x.sock")


def test_no_loop_running_is_one_line(tmp_path):
    p = cli("status", "--socket", str(tmp_path / "none.sock"))
    assert p.returncode == 3 and p.stderr == f"pneuctl: no loop is running at {tmp_path / 'none.sock'} (no socket " \
                                             f"there)\n"
    stale = tmp_path / "stale.sock"
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(stale))
    s.close()
    p = cli("estop", "--socket", str(stale))
    assert p.returncode == 3 and "a stale socket: nobody listens on it" in p.stderr and "Traceback" not in p.stderr
