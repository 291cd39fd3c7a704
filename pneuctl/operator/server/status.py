"""What `status` answers (and `watch` shows): the loop's published status block, the wake-up
latency p99 and the last events.

Everything here is read in the server's process: the status block the loop writes every
10 ms and the loop's wake-latency ring are in the shared memory of the link
(pneuctl.operator.server.link), and the events are the loop's (forwarded through the link)
and the server's own audit lines. Nothing of it asks the loop for anything.
"""

from __future__ import annotations

import math
import time

import numpy as np

from pneuctl.control.supervisor import STATE_NAMES
from pneuctl.operator.server.link import ServerSide

P99_WINDOW = 2500  # the last cycles (1 s at 2.5 kHz) of the latency p99 in status
RECENT = 32  # events kept for status


class RecentEvents:
    """The last events, for status."""

    def __init__(self) -> None:
        self.events: list[dict] = []

    def add(self, e: dict) -> None:
        # overrun summaries and the driver's changed counters come every second on a busy host
        # and would push the transitions, faults and commands out of view: overruns are
        # counted in the status, and of the diagnostics only the latest is kept
        kind = e.get("event")
        if kind == "overruns":
            return
        if kind == "diagnostics":
            self.events = [r for r in self.events if r.get("event") != "diagnostics"]
        self.events.append(e)
        if len(self.events) > RECENT:
            del self.events[:-RECENT]


class StatusView:
    """The loop's state for status and watch, from what `link` shares with the loop."""

    def __init__(self, link: ServerSide, *, period: float, record: str | None, loop_pid: int, started: float):
        self.link = link
        self.period = period
        self.record = record
        self.loop_pid = loop_pid
        self.started = started
        self.recent = RecentEvents()
        self._p99: tuple[float, float | None] = (-1e9, None)

    def snapshot(self, clients: int, events: bool = True) -> dict:
        """The status fields (`clients`: connections the server holds now)."""
        st = self.link.status()
        Ts = self.period
        out = {
            "cycle": int(st["k"]), "t": st["t"], "state": STATE_NAMES.get(int(st["state"]), str(st["state"])),
            "fault": st["fault"], "mode": "unified" if st["unified"] else "impedance",
            "q": _f(st["q"]), "q_d": _f(st["q_d"]), "q_d2": _f(st["q_d2"]),
            "tau_ext_hat": _f(st["tau_ext_hat"]), "tau_d_f": _f(st["tau_d_f"]), "tau_d": _f(st["tau_d"]),
            "rho": _f(st["rho"]), "tank_energy": _f(st["tank_energy"]), "tank_lower": st["tank_lower"],
            "tank_upper": st["tank_upper"], "pid_enabled": bool(st["pid_enabled"]), "stiffness": _f(st["stiffness"]),
            "damping": _f(st["damping"]), "u1": _f(st["u1"]), "u2": _f(st["u2"]),
            "missed": int(st["missed"]), "overruns": int(st["overruns"]), "running": bool(st["running"]),
            "latency_p99_us": self._latency_p99(st), "uptime_s": time.monotonic() - self.started,
            "recording": self.record, "pid": self.loop_pid, "period_ms": Ts * 1e3, "clients": clients,
        }
        if events:
            out["events"] = [{k: v for k, v in e.items() if k != "level"} for e in self.recent.events[-10:]]
        return out

    def _latency_p99(self, st: dict) -> float | None:
        """Wake-up latency p99 over the last P99_WINDOW cycles, from the loop's ring in shared
        memory (computed here, at most twice a second)."""
        now = time.monotonic()
        t, v = self._p99
        if now - t < 0.5:
            return v
        n = self.link.ring
        ran = int(st["k"]) + 1 - int(st["missed"])  # cycles run so far: the ring's write position
        if n == 0 or ran <= 0:
            v = None
        else:
            m = min(ran, n, P99_WINDOW)
            v = round(float(np.percentile(self.link.latencies(ran - m, m), 99)) / 1e3, 1)
        self._p99 = (now, v)
        return v


def _f(x: float) -> float | None:
    """A float for JSON (NaN and inf are not JSON)."""
    x = float(x)
    return x if math.isfinite(x) else None
