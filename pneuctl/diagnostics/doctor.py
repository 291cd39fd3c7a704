"""`pneuctl doctor`: is this machine ready for a bench day? One line per check.

    PASS  kernel      PREEMPT_RT (...)
    WARN  cpufreq     governor powersave on CPUs 0-3; do: cpupower frequency-set -g performance
    FAIL  daqmx       no NI-DAQmx runtime on this machine ...; do: ...

Checks: the kernel's preemption model, this user's real-time priority and locked-memory
limits (against the config's loop.realtime), the CPU frequency governor and isolated CPUs,
a short latency test of the loop's own sleep-then-spin clock (`RealtimeClock`) at the
configured period with a verdict against the config's lateness limits, and whatever the
config's driver declares (`Driver.doctor`: for daqmx the NI-DAQmx runtime and every device and
channel the config names, hal/daqmx/doctor.py; for CAN what python-can itself can tell,
hal/can/doctor.py). A failed check makes the exit status non-zero. The latency test prints
what it measured; it judges, it never asserts.
"""

from __future__ import annotations

import os
import platform
import resource
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hal.contract import DoctorCheck as Check
from pneuctl.runtime.clock import RealtimeClock
from pneuctl.schema.realtime import RealtimeConfig
from pneuctl.system import realtime as rt_module
from pneuctl.system.realtime import (
    CAP_IPC_LOCK,
    CAP_SYS_NICE,
    apply_realtime,
    has_capability,
    memlock_limits,
    release_realtime,
    rtprio_limits,
)

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"
INF = resource.RLIM_INFINITY


# --- the machine --------------------------------------------------------------------------------


def kernel(sys_root: Path = Path("/sys")) -> Check:
    version = platform.version()
    rt = (sys_root / "kernel" / "realtime").read_text().strip() if (sys_root / "kernel" / "realtime").exists() \
        else ""
    release = platform.release()
    if rt == "1" or "PREEMPT_RT" in version:
        return Check(PASS, "kernel", f"PREEMPT_RT ({release})")
    model = next((m for m in ("PREEMPT_DYNAMIC", "PREEMPT", "VOLUNTARY") if m in version), "no forced preemption")
    return Check(WARN, "kernel", f"not PREEMPT_RT ({release}, {model}): wake-ups can come hundreds of us late "
                 f"and, on a VM, 100 ms late (docs/design.md, \"Timing on our machines\")",
                 "boot a PREEMPT_RT kernel for the bench (Debian/Ubuntu: linux-image-rt-amd64), then run this again")


def rtprio(rt: RealtimeConfig) -> Check:
    soft, hard = rtprio_limits()
    need = rt.priority
    required = "sched_fifo" in rt.require
    if need == 0:
        return Check(PASS, "rtprio", "loop.realtime.priority is 0: normal scheduling, no privilege needed")
    who = "root" if os.geteuid() == 0 else "this user"
    if os.geteuid() == 0 or has_capability(CAP_SYS_NICE):
        return Check(PASS, "rtprio", f"{who} has CAP_SYS_NICE: SCHED_FIFO {need} allowed (rtprio limit "
                     f"{'unlimited' if soft == INF else soft})" +
                     ("" if os.geteuid() != 0 else " (a bench runs as a normal user: README, bench)"))
    lim = "unlimited" if soft == INF else str(soft)
    if soft == INF or soft >= need:
        return Check(PASS, "rtprio", f"rtprio limit {lim} >= loop.realtime.priority {need}")
    return Check(FAIL if required else WARN, "rtprio",
                 f"rtprio limit {lim} (hard {hard if hard != INF else 'unlimited'}) < loop.realtime.priority {need}: "
                 f"SCHED_FIFO is refused" + (" and the config requires it" if required else
                                            ", the loop runs with normal scheduling"),
                 "add '@realtime - rtprio 99' to /etc/security/limits.conf, put this user in group realtime, "
                 "log in again (README, bench)")


def memlock(rt: RealtimeConfig) -> Check:
    soft, hard = memlock_limits()
    required = "lock_memory" in rt.require
    if not rt.lock_memory:
        return Check(PASS, "memlock", "loop.realtime.lock_memory is off: no privilege needed")

    def kb(v: int) -> str:
        return "unlimited" if v == INF else f"{v // 1024} kB"

    who = "root" if os.geteuid() == 0 else "this user"
    if os.geteuid() == 0 or has_capability(CAP_IPC_LOCK):
        return Check(PASS, "memlock", f"{who} has CAP_IPC_LOCK: mlockall allowed (limit {kb(soft)})")
    if soft == INF:
        return Check(PASS, "memlock", "memlock limit unlimited: mlockall allowed")
    return Check(FAIL if required else WARN, "memlock",
                 f"memlock limit {kb(soft)} (hard {kb(hard)}): mlockall of the loop's process (hundreds of MB "
                 f"with numpy and numba) is refused" + (" and the config requires it" if required else
                                                       ", the loop runs with pageable memory"),
                 "add '@realtime - memlock unlimited' to /etc/security/limits.conf, log in again (README, bench)")


def wakeup_latency(rt: RealtimeConfig, device: str | None = None) -> Check:
    """Whether the loop can hold its CPU wake-up latency request (loop.realtime.cpu_dma_latency)."""
    device = device or rt_module.PM_QOS_DEVICE
    if rt.cpu_dma_latency is None:
        return Check(PASS, "wakeup", "loop.realtime.cpu_dma_latency is null: the system's idle states, nothing to "
                     "request")
    required = "cpu_dma_latency" in rt.require
    if os.access(device, os.W_OK):
        return Check(PASS, "wakeup", f"{device} writable: the loop holds {rt.cpu_dma_latency} us while it runs")
    why = "does not exist" if not os.path.exists(device) else "is not writable by this user"
    return Check(FAIL if required else WARN, "wakeup",
                 f"{device} {why}: the CPUs may halt between cycles and wake late"
                 + (" and the config requires the request" if required else ""),
                 "a udev rule giving group realtime rw on it (README, bench)")


def governor(sys_root: Path = Path("/sys")) -> Check:
    cpus = sorted((sys_root / "devices" / "system" / "cpu").glob("cpu[0-9]*/cpufreq/scaling_governor"))
    if not cpus:
        return Check(WARN, "cpufreq", "no CPU frequency scaling interface (a VM, or cpufreq disabled): the "
                     "governor cannot be checked", "on the bench machine, check the BIOS power settings")
    govs = {p.parent.parent.name: p.read_text().strip() for p in cpus}
    slow = sorted(c for c, g in govs.items() if g != "performance")
    if not slow:
        return Check(PASS, "cpufreq", f"governor performance on all {len(govs)} CPUs")
    return Check(WARN, "cpufreq", f"governor {', '.join(sorted({govs[c] for c in slow}))} on {', '.join(slow)}: "
                 f"a CPU that slows down between cycles wakes up late", "cpupower frequency-set -g performance")


def isolated(rt: RealtimeConfig, sys_root: Path = Path("/sys")) -> Check:
    f = sys_root / "devices" / "system" / "cpu" / "isolated"
    text = f.read_text().strip() if f.exists() else ""
    iso = _cpu_list(text)
    want = set(rt.cpus)
    if not iso:
        return Check(WARN, "isolcpus", "no isolated CPUs: the loop shares its CPU with everything else",
                     "boot with isolcpus=N nohz_full=N rcu_nocbs=N and set loop.realtime.cpus: [N]")
    if not want:
        return Check(WARN, "isolcpus", f"CPUs {text} are isolated but loop.realtime.cpus is empty",
                     f"set loop.realtime.cpus: [{min(iso)}]")
    if want <= iso:
        return Check(PASS, "isolcpus", f"the loop's CPUs {sorted(want)} are isolated ({text})")
    return Check(WARN, "isolcpus", f"loop.realtime.cpus {sorted(want)} are not all isolated (isolated: {text})",
                 f"set loop.realtime.cpus to isolated CPUs, e.g. [{min(iso)}]")


def _cpu_list(text: str) -> set[int]:
    out: set[int] = set()
    for part in filter(None, text.split(",")):
        a, _, b = part.partition("-")
        out.update(range(int(a), int(b or a) + 1))
    return out


# --- the loop's clock -----------------------------------------------------------------------------


def latency(period: float, rt: RealtimeConfig, late_after: float, late_max: float, seconds: float = 2.0,
            clock: Callable[[float, float], Any] = RealtimeClock) -> Check:
    """The loop's sleep-then-spin clock for `seconds` at `period`, with the loop's OS settings
    where this user may have them: wake-up latency p99 and max, missed cycles, and a verdict
    against the config's lateness limits (watchdog.late_after, late_max)."""
    n = max(10, int(round(seconds / period)))
    lat = np.zeros(n, dtype=np.int64)
    rep = apply_realtime(rt.model_copy(update={"require": []}))
    try:
        c = clock(period, rt.spin_time)
        c.start()
        k = 0
        for i in range(n):
            k = c.wait(k)
            lat[i] = c.latency_ns
            k += 1
        missed = c.total_missed
    finally:
        release_realtime()
    p99, mx = float(np.percentile(lat, 99)) / 1e3, float(lat.max()) / 1e3
    how = ", ".join(rep.applied) or "normal scheduling"
    text = (f"{n} cycles at {period * 1e3:g} ms ({how}): wake-up p99 {p99:.1f} us, max {mx:.1f} us, "
            f"{missed} missed")
    todo = "a PREEMPT_RT kernel, SCHED_FIFO, an isolated CPU (the checks above)"
    if mx > late_max * 1e6:
        return Check(FAIL, "latency", text + f": a cycle this late would be a fault (watchdog.late_max "
                     f"{late_max * 1e3:g} ms)", todo)
    if missed:
        return Check(WARN, "latency", text + f": a run here loses samples in overruns (within watchdog.late_max "
                     f"{late_max * 1e3:g} ms)", todo)
    if p99 > late_after * 1e6:
        return Check(WARN, "latency", text + f": more than 1 % of cycles later than watchdog.late_after "
                     f"{late_after * 1e6:g} us", todo)
    return Check(PASS, "latency", text + f": within watchdog.late_after {late_after * 1e6:g} us and late_max "
                 f"{late_max * 1e3:g} ms")


# --- the driver -----------------------------------------------------------------------------------


def driver_checks(cfg: Any) -> list[Check]:
    """The checks the config's driver declares (`Driver.doctor`: e.g. the NI-DAQmx runtime and
    channels, the CAN interface); a driver that declares none gets one line saying so."""
    from hal import registry

    checks = registry.doctor(cfg.driver, cfg)
    if checks is not None:
        return list(checks)
    if registry.spec(cfg.driver).simulated:
        return [Check(PASS, "driver", f"{cfg.driver}: the simulated plant, no hardware to check")]
    return [Check(WARN, "driver", f"{cfg.driver}: pneuctl doctor has no checks for this driver",
                  "check its hardware with its own tools")]


def run_checks(cfg: Any | None, seconds: float = 2.0, echo: Callable[[str], None] = print) -> list[Check]:
    """Every check, each line echoed as soon as it is known (the latency test takes `seconds`)."""
    from pneuctl.config import LoopConfig
    from pneuctl.schema.watchdog import WatchdogConfig

    loop = cfg.loop if cfg is not None else LoopConfig()
    wd = cfg.watchdog if cfg is not None else WatchdogConfig()
    rt = loop.realtime
    out: list[Check] = []

    def add(*checks: Check) -> None:
        for c in checks:
            out.append(c)
            echo(c.line())

    add(kernel(), rtprio(rt), memlock(rt), wakeup_latency(rt), governor(), isolated(rt))
    add(latency(loop.period, rt, wd.late_after, wd.late_max, seconds))
    if cfg is not None:
        add(*driver_checks(cfg))
    return out
