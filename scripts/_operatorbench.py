"""What the operator benchmarks share (bench_operator, bench_estop, soak_operator): a SIL
config for the loop they run, on a socket of their own, and waiting for its server to answer."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from pneuctl.operator.client import Client, Unreachable

ROOT = Path(__file__).resolve().parents[1]
# a host stall is no fault here: a bench's run must last all its windows (the schema's bounds
# are 10 s and 25000 cycles, 10 s at the loop period)
LATE_NO_FAULT = "watchdog: {late_max: 5.0, late_cycles: 25000}\n"


def loop_config(base: Path, name: str, operator: str, extra: str = "") -> tuple[Path, Path]:
    """(config, socket) in `base`: config/sil.yaml named `name`, the operator socket at
    base/s/NAME.sock with the section's other keys `operator` (flow style, e.g. "rate: 1000"),
    `extra` (YAML lines) and lateness that is no fault."""
    sock = base / "s" / f"{name}.sock"
    cfg = base / f"{name}.yaml"
    cfg.write_text(f"extends: {ROOT / 'config' / 'sil.yaml'}\nname: {name}\n{extra}"
                   f"operator: {{socket: {sock}, {operator}}}\n{LATE_NO_FAULT}")
    return cfg, sock


def connect_when_up(sock: Path, proc: subprocess.Popen, log: Path, within: float, timeout: float = 5.0,
                    status: bool = False) -> Client:
    """A client of the loop `proc` once its server answers (and, with `status`, once a status
    request is answered); exits naming the log when the loop ends or `within` s pass first."""
    end = time.monotonic() + within
    while True:
        try:
            c = Client.connect(sock, timeout=timeout)
            if status:
                c.status()
            return c
        except Unreachable as e:
            if proc.poll() is not None or time.monotonic() > end:
                sys.exit(f"the loop did not start ({e}); see {log}")
            time.sleep(0.1)
