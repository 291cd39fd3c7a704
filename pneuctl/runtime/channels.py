"""The telemetry channels, each declared once with where its value comes from.

A channel's `source` is an attribute path on one of four objects the loop has each cycle:

    c   the ControlCycle (its blocks and the outputs of the last step)
    s   the loop's own copy of this cycle's SensorSample
    L   the loop's per-cycle record (LoopStats: timing, overruns, fault, dropped rows)
    g   the driver's GroundTruth (only when the driver declares capabilities.ground_truth)

`row_function(channels)` compiles the sources into one function that returns the row tuple
(the way `dataclasses` and `namedtuple` build their methods): a row costs what a
hand-written tuple costs, and a name can never drift from its value by position, because
both come from the same declaration. Sources are checked to be plain attribute paths, so
the compiled code can do nothing but read attributes.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pneuctl.recording.telemetry import Channel


def _ch(name: str, unit: str, description: str, source: str, dtype: str = "f8") -> Channel:
    return Channel(name, unit, description, dtype, source)


CONTROL_CHANNELS: tuple[Channel, ...] = (
    _ch("t", "s", "cycle time k * Ts", "c.t"),
    _ch("state", "", "supervisor state (names in the header)", "c.sup.state", "i1"),
    _ch("q", "rad", "joint angle from both encoders (8)", "c.est.q"),
    _ch("dq", "rad/s", "filtered joint velocity", "c.est.dq"),
    _ch("q_d", "rad", "impedance set point", "c.q_d"),
    _ch("q_d2", "rad", "desired trajectory", "c.setpoints.q_d2"),
    _ch("tau_m", "N m", "motor torque from pressures (2),(5)", "c.est.tau_m"),
    _ch("tau_ext_hat", "N m", "momentum observer estimate of the external torque (12)", "c.tau_ext_hat"),
    _ch("tau_d_f", "N m", "desired contact torque", "c.setpoints.tau_d_f"),
    _ch("tau_imp", "N m", "impedance torque (9)", "c.tau_imp"),
    _ch("tau_trq", "N m", "PID torque-controller output (10)", "c.tau_trq"),
    _ch("Gamma", "N m", "torque-controller torque applied after tank and shaping", "c.Gamma"),
    _ch("tau_d", "N m", "joint torque command after saturation (23)", "c.tau_d"),
    _ch("rho", "", "shaping function (24)-(25)", "c.rho"),
    _ch("tank_energy", "J", "tank energy T after this cycle", "c.tank.T"),
    _ch("tank_power_in", "W", "power stored in the tank this cycle", "c.tank.power_in"),
    _ch("tank_power_out", "W", "power drawn from the tank this cycle", "c.tank.power_out"),
    _ch("tank_limited", "", "the tank cut the torque controller's torque this cycle (T at T_l)",
        "c.tank.limited", "i1"),
    _ch("d_imp", "N m s/rad", "impedance damping used this cycle", "c.setpoints.damping"),
    _ch("k_imp", "N m/rad", "impedance stiffness used this cycle", "c.setpoints.stiffness"),
    _ch("pid_enabled", "", "torque PID active (the paper's alpha of (10))", "c.pid.enabled", "i1"),
    _ch("F_d1", "N", "desired tension, cylinder 1", "c.F_d1"),
    _ch("F_d2", "N", "desired tension, cylinder 2", "c.F_d2"),
    _ch("F_t1", "N", "tension from pressures, cylinder 1", "c.est.F_t1"),
    _ch("F_t2", "N", "tension from pressures, cylinder 2", "c.est.F_t2"),
    _ch("u1", "V", "valve voltage 1, as written to the driver", "c.cmd.u1"),
    _ch("u2", "V", "valve voltage 2, as written to the driver", "c.cmd.u2"),
)

SAMPLE_CHANNELS: tuple[Channel, ...] = (
    _ch("p11", "Pa", "pressure, cylinder 1 bore side (measured)", "s.p11"),
    _ch("p12", "Pa", "pressure, cylinder 1 rod side (measured)", "s.p12"),
    _ch("p21", "Pa", "pressure, cylinder 2 bore side (measured)", "s.p21"),
    _ch("p22", "Pa", "pressure, cylinder 2 rod side (measured)", "s.p22"),
    _ch("xp1", "m", "piston 1 position (measured)", "s.x1"),
    _ch("xp2", "m", "piston 2 position (measured)", "s.x2"),
    _ch("sample_index", "", "unwrapped hardware sample index (a repeat: stale data)", "s.index", "i8"),
    _ch("sample_t_ns", "ns", "acquisition time on the driver's timebase", "s.t_ns", "i8"),
    _ch("host_ns", "ns", "host receive time of the sample", "s.host_ns", "i8"),
    _ch("lost", "", "samples the driver knows it lost (cumulative)", "s.lost", "i8"),
    _ch("valid", "", "per-channel validity bits (hal.contract.Channel)", "s.valid", "u1"),
    _ch("status", "", "sample status bits (hal.contract.SensorStatus)", "s.status", "u1"),
)

LOOP_CHANNELS: tuple[Channel, ...] = (
    _ch("compute_ns", "ns", "time spent computing this cycle (watchdog and control step)", "L.compute_ns", "i8"),
    _ch("wake_latency_ns", "ns", "how late the cycle woke after its deadline", "L.latency_ns", "i8"),
    _ch("overrun", "", "cycles skipped just before this one (an overrun)", "L.missed", "i4"),
    _ch("fault", "", "watchdog fault latched", "L.fault", "i1"),
    _ch("rows_dropped", "", "rows the recorder dropped before this one (cumulative; ring full)",
        "L.rows_dropped", "i8"),
)

TRUTH_CHANNELS: tuple[Channel, ...] = (
    _ch("tau_contact", "N m", "true torque of the environment contact on the joint", "g.tau_contact"),
    _ch("contact", "", "true contact flag", "g.contact", "i1"),
    _ch("q_true", "rad", "true joint angle", "g.q"),
    _ch("dq_true", "rad/s", "true joint velocity", "g.dq"),
    _ch("F_t1_true", "N", "true tension, cylinder 1", "g.F_t1"),
    _ch("F_t2_true", "N", "true tension, cylinder 2", "g.F_t2"),
)


def channels(ground_truth: bool) -> tuple[Channel, ...]:
    """Every channel of a recording; the ground truth only for drivers that declare it."""
    return CONTROL_CHANNELS + SAMPLE_CHANNELS + LOOP_CHANNELS + (TRUTH_CHANNELS if ground_truth else ())


@dataclass(slots=True)
class LoopStats:
    """The loop's own values of the current cycle (the `L` of the channel sources)."""

    compute_ns: int = 0
    latency_ns: int = 0
    missed: int = 0
    fault: int = 0
    rows_dropped: int = 0


_SOURCE = re.compile(r"[csLg](\.[A-Za-z_][A-Za-z0-9_]*)+")

Row = Callable[..., tuple]


def row_function(chans: Sequence[Channel]) -> Row:
    """A compiled `row(c, s, L, g) -> tuple` of the channels' sources, in the channels' order."""
    names = set()
    for ch in chans:
        if not _SOURCE.fullmatch(ch.source):
            raise ValueError(f"channel {ch.name}: source must be an attribute path on c, s, L or g "
                             f"(got {ch.source!r})")
        if ch.name in names:
            raise ValueError(f"channel {ch.name}: declared twice")
        names.add(ch.name)
    code = "def row(c, s, L, g):\n    return (" + "".join(f"{ch.source}, " for ch in chans) + ")\n"
    namespace: dict = {}
    exec(compile(code, "<pneuctl telemetry row>", "exec"), namespace)
    return namespace["row"]
