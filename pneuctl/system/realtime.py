"""OS real-time settings of the loop process.

OS settings (SCHED_FIFO, CPU affinity, mlockall, timer slack, the CPUs' wake-up latency) are
applied by `apply_realtime`; each refusal (not root, no rtprio limit, no such CPU) becomes one
warning, or a RealtimeError when the config lists it under `require`.

The wake-up latency is a PM QoS request (/dev/cpu_dma_latency, held open while the loop
runs, as cyclictest does): with 0 us no CPU enters an idle state it would take time to leave,
so a CPU waiting for the next deadline polls instead of halting. On the VMs this matters
most: a halted vCPU leaves the host free to run something else on its core, and the loop
then wakes late and computes on cold caches. scripts/bench_loop.py, alternating with and
without the request, measured the compute's median and tail and the reference loop's
wake-up latency all clearly lower with it (docs/design.md, "The real-time compute's tail").
The cost: every CPU stays busy while the
loop runs. The kernel drops the request when the process ends, however it ends.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import resource
import struct
from dataclasses import dataclass, field

from pneuctl.schema.realtime import RealtimeConfig, Requirement

PM_QOS_DEVICE = "/dev/cpu_dma_latency"


class RealtimeError(RuntimeError):
    """A setting the config requires could not be applied: the loop does not start."""


@dataclass
class RealtimeReport:
    applied: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


_libc = None


def _lib():
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    return _libc


MCL_CURRENT, MCL_FUTURE = 1, 2
PR_SET_TIMERSLACK = 29
CAP_IPC_LOCK, CAP_SYS_NICE = 14, 23  # capability bits (linux/capability.h)


def _limit_text(v: int) -> str:
    return "unlimited" if v == resource.RLIM_INFINITY else str(v)


def rtprio_limits() -> tuple[int, int]:
    """This process's RLIMIT_RTPRIO (soft, hard): the highest SCHED_FIFO priority it may take."""
    return resource.getrlimit(resource.RLIMIT_RTPRIO)


def memlock_limits() -> tuple[int, int]:
    """This process's RLIMIT_MEMLOCK (soft, hard) in bytes."""
    return resource.getrlimit(resource.RLIMIT_MEMLOCK)


def has_capability(bit: int) -> bool:
    """The capability is in this process's effective set (root has them all)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> bit & 1)
    except OSError:
        pass
    return os.geteuid() == 0


def fifo_privilege(priority: int) -> str:
    """What SCHED_FIFO at `priority` needs, and what this user has (one clause, for messages)."""
    soft, hard = rtprio_limits()
    return (f"needs an rtprio limit >= {priority} or CAP_SYS_NICE; this user's rtprio limit is {_limit_text(soft)} "
            f"(hard {_limit_text(hard)}): grant it for a group in /etc/security/limits.conf ('@realtime - rtprio "
            f"99') and log in again, or 'ulimit -r 99' within the hard limit (README, bench)")


def memlock_privilege() -> str:
    """What mlockall needs, and what this user has."""
    soft, hard = memlock_limits()

    def kb(v: int) -> str:
        return "unlimited" if v == resource.RLIM_INFINITY else f"{v // 1024} kB"

    return (f"needs a memlock limit of unlimited or CAP_IPC_LOCK; this user's memlock limit is {kb(soft)} (hard "
            f"{kb(hard)}): grant it for a group in /etc/security/limits.conf ('@realtime - memlock unlimited') "
            f"and log in again, or 'ulimit -l unlimited' within the hard limit (README, bench)")


def apply_realtime(cfg: RealtimeConfig) -> RealtimeReport:
    """Apply the OS side of `cfg` to this process; warnings for what the system refuses."""
    rep = RealtimeReport()

    def refused(what: Requirement, msg: str) -> None:
        if what in cfg.require:
            raise RealtimeError(f"loop.realtime: {msg}, and the config requires {what} "
                                f"(remove it from loop.realtime.require to run without it)")
        rep.warnings.append(f"{msg}; running without it")

    if cfg.priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.priority))
            rep.applied.append(f"SCHED_FIFO priority {cfg.priority}")
        except (PermissionError, OSError, AttributeError) as e:
            refused("sched_fifo", f"SCHED_FIFO priority {cfg.priority} refused ({_why(e)}; "
                    f"{fifo_privilege(cfg.priority)})")
    elif "sched_fifo" in cfg.require:
        raise RealtimeError("loop.realtime: require lists sched_fifo but priority is 0")
    if cfg.cpus:
        before = os.sched_getaffinity(0)
        try:
            os.sched_setaffinity(0, set(cfg.cpus))
            got = os.sched_getaffinity(0)
            if got != set(cfg.cpus):  # Linux quietly drops CPUs that do not exist
                os.sched_setaffinity(0, before)
                raise ValueError(f"only CPUs {sorted(got)} of them exist")
            rep.applied.append(f"CPU affinity {sorted(cfg.cpus)}")
        except (OSError, ValueError) as e:
            refused("affinity", f"CPU affinity {sorted(cfg.cpus)} refused ({_why(e)}; this machine has CPUs "
                    f"{sorted(os.sched_getaffinity(0))})")
    if cfg.lock_memory:
        if _lib().mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            rep.applied.append("memory locked (mlockall)")
        else:
            refused("lock_memory", f"mlockall refused ({os.strerror(ctypes.get_errno())}; {memlock_privilege()})")
    if _lib().prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(cfg.timer_slack_ns), 0, 0, 0) == 0:
        rep.applied.append(f"timer slack {cfg.timer_slack_ns} ns")
    else:
        refused("timer_slack", f"timer slack refused ({os.strerror(ctypes.get_errno())})")
    if cfg.cpu_dma_latency is not None:
        try:
            _hold_wakeup_latency(cfg.cpu_dma_latency)
            rep.applied.append(f"CPU wake-up latency {cfg.cpu_dma_latency} us ({PM_QOS_DEVICE})")
        except OSError as e:
            refused("cpu_dma_latency", f"CPU wake-up latency {cfg.cpu_dma_latency} us refused ({PM_QOS_DEVICE}: "
                    f"{_why(e)}; needs write access to it: root, or a udev rule giving the realtime group "
                    f"rw (README, bench))")
    return rep


_pm_qos_fd: int | None = None  # the open PM QoS request; closing it ends the request


def _hold_wakeup_latency(us: int) -> None:
    global _pm_qos_fd
    fd = os.open(PM_QOS_DEVICE, os.O_WRONLY)  # not inherited by child processes (PEP 446)
    try:
        os.write(fd, struct.pack("i", us))
    except OSError:
        os.close(fd)
        raise
    _end_wakeup_latency()
    _pm_qos_fd = fd


def _end_wakeup_latency() -> None:
    global _pm_qos_fd
    if _pm_qos_fd is not None:
        try:
            os.close(_pm_qos_fd)
        except OSError:
            pass
        _pm_qos_fd = None


def _why(e: BaseException) -> str:
    return e.strerror if isinstance(e, OSError) and e.strerror else str(e)


def release_realtime() -> None:
    """Back to normal scheduling and the system's idle states (for the shutdown work after the loop)."""
    _end_wakeup_latency()
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (PermissionError, OSError, AttributeError):
        pass


class GcFreeze:
    """Context: collect once, freeze the survivors and switch the collector off."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self._was = gc.isenabled()

    def __enter__(self) -> "GcFreeze":
        if self.enabled:
            gc.collect()
            gc.freeze()
            gc.disable()
        return self

    def __exit__(self, *exc) -> None:
        if self.enabled:
            gc.unfreeze()
            if self._was:
                gc.enable()
