"""`pneuctl doctor`: is this machine ready for a bench day? One line per check.

    PASS  kernel      PREEMPT_RT (...)
    WARN  cpufreq     governor powersave on CPUs 0-3; do: cpupower frequency-set -g performance
    FAIL  daqmx       no NI-DAQmx runtime on this machine ...; do: ...

Checks: the kernel's preemption model, this user's real-time priority and locked-memory
limits (against the config's loop.realtime), the CPU frequency governor and isolated CPUs,
a short latency test of the loop's own sleep-then-spin clock (`RealtimeClock`) at the
configured period with a verdict against the config's lateness limits, and the config's
driver: for daqmx the NI-DAQmx runtime and every device and channel the config names (the
same checks the driver makes at start), for CAN what python-can itself can tell (the
interface opens, its protocol: classic or FD, its state). A failed check makes the exit
status non-zero. The latency test prints what it measured; it judges, it never asserts.
"""

from __future__ import annotations

import os
import platform
import resource
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pneuctl.runtime import realtime as rt_module
from pneuctl.runtime.clock import RealtimeClock
from pneuctl.runtime.realtime import (
    CAP_IPC_LOCK,
    CAP_SYS_NICE,
    RealtimeConfig,
    apply_realtime,
    has_capability,
    memlock_limits,
    release_realtime,
    rtprio_limits,
)

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"
INF = resource.RLIM_INFINITY


@dataclass
class Check:
    status: str
    name: str
    text: str
    todo: str = ""

    def line(self) -> str:
        return f"{self.status}  {self.name:<11} {self.text}" + (f"; do: {self.todo}" if self.todo else "")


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
                 f"and, on a VM, 100 ms late (DESIGN.md 7)",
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


def daqmx_checks(cfg: Any, simulated: bool = False) -> list[Check]:
    from hal.daqmx.driver import DaqmxSetupError, daq_text, hardware_findings, import_nidaqmx

    try:
        nx = import_nidaqmx()
    except DaqmxSetupError as e:
        return [Check(FAIL, "nidaqmx", str(e).removeprefix("daqmx: "), "pip install 'pneuctl[daqmx]'")]
    out = [Check(PASS, "nidaqmx", f"package {getattr(nx, '__version__', '')} installed".replace("  ", " "))]
    scope: Any = None
    if simulated:
        from hal.daqmx.simulated import SimulatedDaqmxDriver

        scope = SimulatedDaqmxDriver.from_config(cfg).device.installed()
        out.append(Check(PASS, "daqmx", "driver daqmx-sim: the checks below ask the SIMULATED device "
                         "(hal/daqmx/simulated.py)"))
    try:
        if scope is not None:
            scope.__enter__()
        try:
            system = nx.system.System.local()
            v = system.driver_version
        except nx.errors.DaqNotFoundError as e:
            out.append(Check(FAIL, "daqmx", f"no NI-DAQmx runtime on this machine ({type(e).__name__})",
                             "install NI-DAQmx for Linux (NI's repository packages ni-daqmx), reboot, list the "
                             "devices with nilsdev"))
            return out
        except nx.errors.DaqError as e:
            out.append(Check(FAIL, "daqmx", f"the NI-DAQmx runtime does not answer ({daq_text(e)})",
                             "check the installation with nilsdev / NI MAX"))
            return out
        names = list(system.devices.device_names)
        out.append(Check(PASS, "daqmx", f"NI-DAQmx {v.major_version}.{v.minor_version}.{v.update_version}, "
                         f"devices: {', '.join(names) or 'none'}"))
        for f in hardware_findings(nx, system, cfg.daqmx, cfg.loop.period):
            status = {"pass": PASS, "warn": WARN, "fail": FAIL}[f.status]
            where = f.path if f.path.startswith("loop") else f"daqmx.{f.path}"
            out.append(Check(status, "daqmx", f"{where}: {f.text}",
                             "" if status == PASS else "fix the name in the config or the device in NI MAX"))
        if cfg.daqmx.watchdog.use != "off":
            out.append(Check(PASS, "daqmx", f"watchdog {cfg.daqmx.watchdog.use}: armed and checked at start (a "
                             f"watchdog task here would reserve {cfg.daqmx.watchdog_device})"))
    finally:
        if scope is not None:
            scope.__exit__(None, None, None)
    return out


def can_checks(section: Any) -> list[Check]:
    """What python-can itself can tell about the configured interface (opened and closed, never
    written to): that it opens, its protocol (classic CAN or FD) against the config, its state."""
    try:
        import can
    except ImportError as e:
        return [Check(FAIL, "can", f"python-can is not installed ({e})", "pip install python-can")]

    def get(*names: str) -> Any:
        return next((getattr(section, n) for n in names if getattr(section, n, None) is not None), None)

    interface = get("interface", "bustype")
    channel = get("channel")
    fd = get("fd")
    bitrate = get("bitrate", "nominal_bitrate")
    data_bitrate = get("data_bitrate")
    if interface is None:
        return [Check(WARN, "can", "the can: section names no interface: nothing to check",
                      "set can.interface (socketcan, virtual, ...)")]
    out = []
    kw: dict[str, Any] = {"interface": interface, "channel": channel}
    if fd is not None:
        kw["fd"] = bool(fd)
    if bitrate is not None:
        kw["bitrate"] = bitrate
    if data_bitrate is not None:
        kw["data_bitrate"] = data_bitrate
    try:
        bus = can.Bus(**kw)
    except Exception as e:
        return [Check(FAIL, "can", f"python-can cannot open {interface} {channel}: {type(e).__name__}: {e}",
                      "check the interface (ip -details link show; for SocketCAN: ip link set CHANNEL up type "
                      "can bitrate ... dbitrate ... fd on)")]
    try:
        proto = getattr(getattr(bus, "protocol", None), "name", "unknown")
        state = getattr(getattr(bus, "state", None), "name", "unknown")
        out.append(Check(PASS, "can", f"{interface} {channel} opens: protocol {proto}, state {state}"))
        # python-can's virtual bus carries FD frames whatever protocol it reports
        if fd and interface != "virtual" and proto not in ("CAN_FD", "CAN_FD_NON_ISO", "unknown"):
            out.append(Check(FAIL, "can", f"the config asks for CAN FD but {channel} is {proto}",
                             "enable FD on the interface (SocketCAN: ... type can fd on dbitrate ...)"))
        if state not in ("ACTIVE", "unknown"):
            out.append(Check(WARN, "can", f"bus state {state}", "check termination and the other nodes"))
        if bitrate is not None:
            out.append(Check(WARN if interface == "socketcan" else PASS, "can",
                             f"bitrate {bitrate}" + (f", data bitrate {data_bitrate}" if data_bitrate else "") +
                             (": set by the OS for SocketCAN, python-can cannot read it back" if interface ==
                              "socketcan" else ": passed to the interface"),
                             "ip -details link show " + str(channel) if interface == "socketcan" else ""))
    finally:
        bus.shutdown()
    return out


def driver_checks(cfg: Any) -> list[Check]:
    from hal import registry

    spec = registry.spec(cfg.driver)
    cls = spec.load_driver()
    from hal.daqmx.driver import DaqmxDriver

    if issubclass(cls, DaqmxDriver):  # by what the driver is, not by its name
        return daqmx_checks(cfg, simulated=spec.simulated)
    if spec.section == "can":  # the CAN driver's section (being written): what python-can can tell
        return can_checks(cfg.driver_section)
    if spec.simulated:
        return [Check(PASS, "driver", f"{cfg.driver}: the simulated plant, no hardware to check")]
    return [Check(WARN, "driver", f"{cfg.driver}: pneuctl doctor has no checks for this driver",
                  "check its hardware with its own tools")]


def run_checks(cfg: Any | None, seconds: float = 2.0, echo: Callable[[str], None] = print) -> list[Check]:
    """Every check, each line echoed as soon as it is known (the latency test takes `seconds`)."""
    from pneuctl.config import LoopConfig
    from pneuctl.runtime.watchdog import WatchdogConfig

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
