"""What a person sees of a running loop: `pneuctl status` lines and the `pneuctl watch` screen.

`watch` polls `status` about 10 times a second over one connection and only observes: it
sends nothing else, so quitting it (Ctrl-C) changes nothing in the loop. The torque trace
is built here from the successive snapshots (the loop keeps no history for it).
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any, Callable

from pneuctl.operator.client import Client
from pneuctl.operator.replies import printable

SPARK = "▁▂▃▄▅▆▇█"
TRACE = 60  # samples of the torque trace (6 s at 10 Hz)


def _n(x: Any, fmt: str = ".4f", unit: str = "") -> str:
    if x is None:
        return "-"
    return f"{x:{fmt}}" + (f" {unit}" if unit else "")


def status_lines(st: dict) -> list[str]:
    """`pneuctl status` in words, one aspect a line (`st` checked: pneuctl.operator.replies.status)."""
    fault = printable(st.get("fault") or "none")
    return [
        f"state       {printable(st['state'])} (mode {printable(st['mode'])}, "
        f"PID {'on' if st['pid_enabled'] else 'off'}), fault {fault}",
        f"angle       q {_n(st['q'])} rad, q_d {_n(st['q_d'])} rad, q_d2 {_n(st['q_d2'])} rad",
        f"torque      desired tau_d_f {_n(st['tau_d_f'], '.3f')} N m, estimated tau_ext_hat "
        f"{_n(st['tau_ext_hat'], '.3f')} N m, command tau_d {_n(st['tau_d'], '.3f')} N m",
        f"impedance   stiffness {_n(st['stiffness'], '.4g')} N m/rad, damping {_n(st['damping'], '.4g')} N m s/rad",
        f"tank        {_n(_mJ(st['tank_energy']), '.3f')} mJ in [{_mJ(st['tank_lower']):.3f}, "
        f"{_mJ(st['tank_upper']):.3f}] mJ, rho {_n(st['rho'], '.3f')}",
        f"valves      u1 {_n(st['u1'], '.3f')} V, u2 {_n(st['u2'], '.3f')} V",
        f"loop        cycle {st['cycle']} ({st['t']:.3f} s), {st['missed']} missed in {st['overruns']} overruns, "
        f"wake latency p99 {_n(st['latency_p99_us'], '.1f')} us (last 1 s), uptime {st['uptime_s']:.1f} s, "
        f"pid {st['pid']}",
        f"recording   {printable(st['recording'] or 'none')}",
    ]


def _mJ(x: float | None) -> float | None:
    return None if x is None else x * 1e3


def event_line(e: dict) -> str:
    t = e.get("t")
    head = f"{t:9.4f} s  " if isinstance(t, (int, float)) else " " * 13
    kind = e.get("event", "?")
    if kind == "command":  # an operator's or a scenario's command, with its result
        who = f"uid {e['uid']}, " if "uid" in e else ""
        cyc = f"cycle {e['cycle']}" if e.get("cycle") is not None else "not taken"
        line = (head + f"command {e.get('command')!r} {'accepted' if e.get('accepted') else 'refused'} "
                f"({who}{cyc}): {e.get('message', '')}")
    elif kind == "operator refused":
        line = head + f"operator refused uid {e.get('uid')}: {e.get('why', '')}"
    else:
        skip = {"t", "event", "wall_time", "level"}
        detail = ", ".join(f"{k}={v}" for k, v in e.items() if k not in skip)
        line = head + str(kind) + (f": {detail}" if detail else "")
    return printable(line, 400)


def spark(values: list[float], lo: float, hi: float) -> str:
    if not values:
        return ""
    span = hi - lo if hi > lo else 1.0
    return "".join(SPARK[_index((v - lo) / span * (len(SPARK) - 1) + 0.5, len(SPARK) - 1)] for v in values)


def _index(x: float, top: int) -> int:
    """int(x) within [0, top]: an infinity (a value far beyond the span) at its end, 0 for NaN
    (a span so wide it overflowed)."""
    if math.isfinite(x):
        return min(top, max(0, int(x)))
    return top if x > 0 else 0


def bar(value: float | None, lo: float, hi: float, width: int = 30) -> tuple[str, int]:
    """A bar of value over [0, hi] (the tank's upper bound), and where the lower bound lo is on it."""
    mark = _index(lo / hi * width + 0.5, width - 1) if hi > 0 else 0
    if value is None or hi <= 0:
        return "?" * width, mark
    n = _index(value / hi * width + 0.5, width)
    return "█" * n + "░" * (width - n), mark


class Watch:
    """The live view: render(status) -> a rich renderable; run() polls and redraws at ~10 Hz."""

    def __init__(self, path: str):
        self.path = path
        self.desired: deque[float] = deque(maxlen=TRACE)
        self.estimated: deque[float] = deque(maxlen=TRACE)

    def add(self, st: dict) -> None:
        for d, key in ((self.desired, "tau_d_f"), (self.estimated, "tau_ext_hat")):
            v = st.get(key)
            d.append(v if v is not None else 0.0)

    def render(self, st: dict):
        from rich import box
        from rich.panel import Panel
        from rich.table import Table
        from rich.text import Text

        g = Table.grid(padding=(0, 1))
        g.add_column(style="bold cyan", no_wrap=True)
        g.add_column()
        fault = printable(st["fault"]) if st.get("fault") else None
        state = Text(printable(st["state"]), style="bold red" if st["state"] == "FAULT" else "bold green")
        state.append(f"   mode {printable(st['mode'])}   PID {'on' if st['pid_enabled'] else 'off'}   ", style="")
        state.append("fault: ", style="")
        state.append(fault or "none", style="bold red" if fault else "green")
        g.add_row("state", state)
        g.add_row("angle", f"q {_n(st['q'], '+.4f')} rad   set point q_d {_n(st['q_d'], '+.4f')} rad   "
                           f"q_d2 {_n(st['q_d2'], '+.4f')} rad")
        g.add_row("torque", f"desired {_n(st['tau_d_f'], '+.3f')} N m   estimated {_n(st['tau_ext_hat'], '+.3f')} N m"
                            f"   command {_n(st['tau_d'], '+.3f')} N m")
        vals = list(self.desired) + list(self.estimated)
        lo, hi = (min(vals), max(vals)) if vals else (0.0, 1.0)
        if hi - lo < 0.02:  # a flat trace stays flat instead of magnifying noise
            mid = 0.5 * hi + 0.5 * lo  # halves first: the sum of two huge values would overflow
            lo, hi = mid - 0.01, mid + 0.01
        trace = Text()
        trace.append(spark(list(self.desired), lo, hi), style="yellow")
        trace.append("  desired\n")
        trace.append(spark(list(self.estimated), lo, hi), style="magenta")
        trace.append(f"  estimated   [{lo:+.3f}, {hi:+.3f}] N m, last {len(self.desired) / 10:.0f} s")
        g.add_row("", trace)
        chars, mark = bar(st["tank_energy"], st["tank_lower"], st["tank_upper"])
        tank = Text()
        low = st["tank_energy"] is not None and st["tank_energy"] <= st["tank_lower"] * 1.05
        for i, ch in enumerate(chars):  # the lower bound T_l as a bar of its own
            tank.append("┃" if i == mark else ch, style="bold red" if i == mark else
                        ("red" if low else "green") if ch == "█" else "grey37")
        tank.append(f" {_n(_mJ(st['tank_energy']), '.3f')} mJ  (┃ lower {_mJ(st['tank_lower']):.3f}, upper "
                    f"{_mJ(st['tank_upper']):.3f} mJ)")
        g.add_row("tank", tank)
        g.add_row("rho", f"{_n(st['rho'], '.3f')}")
        g.add_row("impedance", f"k {_n(st['stiffness'], '.4g')} N m/rad   d {_n(st['damping'], '.4g')} N m s/rad   "
                               f"valves u1 {_n(st['u1'], '.2f')} V  u2 {_n(st['u2'], '.2f')} V")
        g.add_row("loop", f"cycle {st['cycle']} ({st['t']:.2f} s)   {st['missed']} missed in {st['overruns']} "
                          f"overruns   wake latency p99 {_n(st['latency_p99_us'], '.1f')} us   "
                          f"uptime {st['uptime_s']:.0f} s   {st['clients']} clients")
        ev = Text()
        for e in st.get("events", [])[-6:]:
            ev.append(event_line(e)[:150] + "\n", style="red" if e.get("event") == "fault" else "")
        g.add_row("events", ev)
        return Panel(g, title=f"pneuctl watch  {printable(self.path)}  (pid {st['pid']}, {st['period_ms']:g} ms cycle)",
                     subtitle="Ctrl-C quits (the loop goes on)", box=box.ROUNDED, expand=False)

    def run(self, client: Client, period: float = 0.1, frames: int | None = None,
            console: Any = None, sleep: Callable[[float], None] = time.sleep) -> None:
        """Poll and redraw until Ctrl-C (or `frames` frames); client errors (Unreachable, Refused)
        propagate."""
        from rich.console import Console
        from rich.live import Live

        con = console or Console()
        st = client.status()
        self.add(st)
        n = 1
        with Live(self.render(st), console=con, refresh_per_second=10, auto_refresh=False) as live:
            try:
                while frames is None or n < frames:
                    t0 = time.monotonic()
                    st = client.status()
                    self.add(st)
                    live.update(self.render(st), refresh=True)
                    n += 1
                    sleep(max(0.0, period - (time.monotonic() - t0)))
            except KeyboardInterrupt:
                pass
