"""`loop.realtime`: the OS real-time settings of the loop process (applied by
pneuctl/system/realtime.py, checked by `pneuctl doctor`)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from hal.model.params import Strict

Requirement = Literal["sched_fifo", "affinity", "lock_memory", "timer_slack", "cpu_dma_latency"]


class RealtimeConfig(Strict):
    priority: int = Field(80, ge=0, le=99, description="SCHED_FIFO priority; 0 keeps normal scheduling")
    cpus: list[Annotated[int, Field(ge=0, le=8191)]] = Field(
        [], max_length=8192, description="CPU affinity of the loop process; [] = any CPU; CPU numbers 0 .. 8191 "
        "(the kernel's largest NR_CPUS)")
    lock_memory: bool = Field(True, description="mlockall(MCL_CURRENT | MCL_FUTURE): no page faults in the loop")
    freeze_gc: bool = Field(True, description="gc.freeze() and gc.disable() while the loop runs")
    timer_slack_ns: int = Field(1, ge=1, le=100_000_000, description="prctl(PR_SET_TIMERSLACK): how late the "
                                "kernel may wake us, ns; at most 0.1 s, the longest loop period")
    spin_time: float = Field(2.0e-4, ge=0, le=0.01,
                             description="stop sleeping this long before a deadline, then spin, s")
    cpu_dma_latency: int | None = Field(0, ge=0, le=1_000_000,
                                        description="PM QoS request held while the loop runs, us: the longest "
                                        "any CPU may take to wake from idle (0: no CPU halts; null: the "
                                        "system's own setting)")
    require: list[Requirement] = Field([], description="settings without which the loop refuses to start")
