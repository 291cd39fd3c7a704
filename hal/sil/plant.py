"""The simulated pneumatic joint: state, RK4 integration in sub-steps, sensors, environment.

Public API for notebooks and external tests:

    plant = hal.sil.Plant.from_config("config/sil.yaml")
    plant.advance(u1, u2, duration)     # hold both valve voltages for `duration` s of sim time
    plant.state.q, plant.state.p12      # SI units
    plant.sensors()                     # the SensorSample a driver would read now
    plant.set_contact(angle=-0.01)      # place / move the contact; plant.remove_contact()
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from hal.configfile import ConfigError, load_tree, problem_lines, validate
from hal.contract import ALL_VALID, DriverError, GroundTruth, SensorSample, SensorStatus
from hal.model import cylinder, joint
from hal.model.cylinder import tension
from hal.model.dynamics import (
    DQ,
    ENV_CONTACT,
    ENV_DC,
    ENV_KC,
    ENV_LOCKED,
    ENV_QC,
    ENV_TAU,
    M11,
    N_ENV,
    N_STATE,
    P11,
    P12,
    P21,
    P22,
    P_BOUND_FACTOR,
    STATE_NAMES,
    VS1,
    VS2,
    XS1,
    XS2,
    Q,
    check_state,
    new_scratch,
    rk4,
)
from hal.model.flat import flatten, unflatten
from hal.model.jit import entry_point, jit_exact
from hal.model.joint import contact_torque, end_stop_torque
from hal.model.params import ModelParams, PlantConfig
from hal.sil import sensors
from hal.sil.config import SilConfig, plant_problems
from hal.sil.sensors import SensorModel, transduce


@jit_exact(sensors.__file__)
def _advance_and_sense(x, u1, u2, env, pv, h, n, h_rest, scratch, noise, row, consts, r):  # type: ignore[no-untyped-def]
    """rk4 (as Plant.advance calls it), then the sensors' sample of the new state
    (sensors.transduce with noise[row]): the sil driver's read in one compiled call.
    Returns (steps done, diverged variable or -1 (-2, -3: u1, u2 not finite), the six
    channels)."""
    if not math.isfinite(u1):
        return 0, -2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if not math.isfinite(u2):
        return 0, -3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    done, bad = rk4(x, u1, u2, env, pv, h, n, h_rest, scratch)
    if bad >= 0:
        return done, bad, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    rq = r * x[Q]  # q r = -x_p1 = x_p2, as Plant.measure
    p11, p12, p21, p22, x1, x2 = transduce(x[P11], x[P12], x[P21], x[P22], -rq, rq, noise[row], consts)
    return done, -1, p11, p12, p21, p22, x1, x2


@jit_exact()
def _truth(x, env, pv):  # type: ignore[no-untyped-def]
    """Plant.truth's values but t: (q, dq, F_t1, F_t2, tau_m, tau_contact, tau_env, contact, slack).
    The model's equations inlined without fastmath compute what their Python forms compute."""
    P = unflatten(pv)
    q = x[Q]
    dq = x[DQ]
    F1 = tension(x[P11], x[P12], P)
    F2 = tension(x[P21], x[P22], P)
    tau_env = env[ENV_TAU] + end_stop_torque(q, dq, P)  # env_torque, keeping the contact's share
    tau_c = 0.0
    touching = False
    if env[ENV_CONTACT] != 0.0:
        c = contact_torque(q, dq, env[ENV_QC], env[ENV_KC], env[ENV_DC])
        tau_env += c
        if q < env[ENV_QC]:
            tau_c = c
            touching = True
    return q, dq, F1, F2, P.r * (F1 - F2), tau_c, tau_env, touching, F1 < 0.0 or F2 < 0.0


class PlantDivergedError(DriverError):
    """The integration left the physical domain (NaN, infinity, impossible pressure or angle)."""


class PlantState:
    """Read-only view of the plant state vector with named attributes (SI units)."""

    __slots__ = ("_x",)

    def __init__(self, x: np.ndarray):
        self._x = x

    q = property(lambda s: float(s._x[Q]))
    dq = property(lambda s: float(s._x[DQ]))
    p11 = property(lambda s: float(s._x[P11]))
    p12 = property(lambda s: float(s._x[P12]))
    p21 = property(lambda s: float(s._x[P21]))
    p22 = property(lambda s: float(s._x[P22]))
    xs1 = property(lambda s: float(s._x[XS1]))
    xs2 = property(lambda s: float(s._x[XS2]))
    masses = property(lambda s: tuple(float(v) for v in s._x[M11:M11 + 4]))

    def as_dict(self) -> dict[str, float]:
        return {n: float(v) for n, v in zip(STATE_NAMES, self._x)}

    def __repr__(self) -> str:
        return ("PlantState(q={:.5f} rad, dq={:.4f} rad/s, p11={:.0f}, p12={:.0f}, p21={:.0f}, p22={:.0f} Pa)"
                .format(self.q, self.dq, self.p11, self.p12, self.p21, self.p22))


@dataclass(frozen=True)
class Contact:
    angle: float  # q_c, rad: the link is blocked below it
    stiffness: float  # N m/rad
    damping: float  # N m s/rad


def initial_pressures(P: ModelParams, q: float, pretension: float, bore: float) -> list[float]:
    """Chamber pressures at which both tendons carry `pretension` and hold the link against gravity."""
    half = joint.gravity_torque.py_func(q, P) / (2.0 * P.r)
    out = []
    for F in (pretension + half, pretension - half):
        p_rod = (F + bore * P.A1 - P.P_atm * P.Ar) / P.A2
        out += [bore, p_rod]
    return out


class Plant:
    """Simulated antagonistic pneumatic joint, integrated with classical RK4 at `sil.step`."""

    def __init__(self, params: ModelParams, sil: SilConfig | None = None):
        sil = sil or SilConfig()
        self.params = params
        self._pv = flatten(params)  # what the compiled integrator takes (hal/model/flat.py)
        self.sil = sil
        self.h = sil.step
        self.x = np.zeros(N_STATE)
        self.env = np.zeros(N_ENV)
        self._scratch = new_scratch()
        self.t = 0.0
        self._seq = 0
        self._diverged: str | None = None
        self.sensor_model = SensorModel(sil.sensors, sil.seed)
        ini = sil.initial
        p = ini.pressures or initial_pressures(params, ini.q, ini.pretension, ini.bore_pressure)
        pmax = P_BOUND_FACTOR * params.P_sup
        for name, v in zip(("p11", "p12", "p21", "p22"), p):
            if not (0.0 < v <= pmax):
                raise ConfigError(f"sil.initial: {name} would be {v:.4g} Pa; choose pretension/bore_pressure "
                                  f"or pressures so that every chamber is in (0, {pmax:.3g}] Pa")
        self.set_state(q=ini.q, dq=ini.dq, p11=p[0], p12=p[1], p21=p[2], p22=p[3],
                       xs1=ini.spool[0], xs2=ini.spool[1])
        c = sil.contact
        self.env[ENV_KC] = c.stiffness
        self.env[ENV_DC] = c.damping
        self.env[ENV_QC] = c.q_c
        self.env[ENV_CONTACT] = 1.0 if c.enabled else 0.0
        self.state = PlantState(self.x)
        self._warm_up()

    @classmethod
    def from_config(cls, path: str | os.PathLike) -> "Plant":
        """Build a plant from a config file (its `plant:` and `sil:` sections)."""
        tree = load_tree(path)
        plant_cfg = validate(PlantConfig, tree, "plant")
        sil_cfg = validate(SilConfig, tree, "sil")
        problems = plant_problems(plant_cfg, sil_cfg)
        if problems:
            raise ConfigError(problem_lines(tree, problems))
        return cls(ModelParams.from_config(plant_cfg), sil_cfg)

    def _warm_up(self) -> None:
        # compile (or load from numba's cache) now, never inside a timed loop; called through
        # their entry points, without the dispatcher's typing of every argument per call
        # (docs/design.md, "The sil driver's read"), so each argument must always have the
        # type it has here
        x = self.x.copy()
        self._rk4 = entry_point(rk4, x, 5.0, 5.0, self.env, self._pv, self.h, 1, 0.5 * self.h, self._scratch)
        self._rk4(x, 5.0, 5.0, self.env, self._pv, self.h, 1, 0.5 * self.h, self._scratch)
        sm = self.sensor_model
        self._read = entry_point(_advance_and_sense, x, 5.0, 5.0, self.env, self._pv, self.h, 1, 0.0,
                                 self._scratch, sm.noise, 0, sm.consts, 0.5)
        self._steps_of: dict[float, tuple[int, float, float]] = {}
        self._truth = entry_point(_truth, self.x, self.env, self._pv)

    # --- state ------------------------------------------------------------------------------
    def set_state(self, *, q: float | None = None, dq: float | None = None, p11: float | None = None,
                  p12: float | None = None, p21: float | None = None, p22: float | None = None,
                  xs1: float | None = None, xs2: float | None = None) -> None:
        """Set parts of the state; gas masses follow the pressures (m = P V / (R T))."""
        P = self.params
        for idx, v in ((Q, q), (DQ, dq), (P11, p11), (P12, p12), (P21, p21), (P22, p22), (XS1, xs1), (XS2, xs2)):
            if v is not None:
                self.x[idx] = v
        if xs1 is not None:
            self.x[VS1] = 0.0
        if xs2 is not None:
            self.x[VS2] = 0.0
        for k, V in enumerate(self.volumes()):
            self.x[M11 + k] = self.x[P11 + k] * V / (P.R * P.T)
        self._diverged = None
        # rk4 checks the state only after each step, and one step can carry a state set
        # outside the physical domain (say p11 = -1 Pa) back inside unnoticed: check it here
        bad = check_state.py_func(self.x, P)
        if bad >= 0:
            name = STATE_NAMES[bad]
            self._diverged = (f"SIL plant state set outside the physical domain at t = {self.t:.6f} s: "
                              f"{name} = {self.x[bad]:.6g} ({_bound_text(name, P)})")

    def volumes(self) -> tuple[float, float, float, float]:
        """Chamber volumes V11, V12, V21, V22 at the current angle, m^3."""
        P = self.params
        xp1, xp2 = cylinder.piston_positions.py_func(self.x[Q], P)
        return (*cylinder.chamber_volumes.py_func(xp1, P), *cylinder.chamber_volumes.py_func(xp2, P))

    def tensions(self) -> tuple[float, float]:
        P = self.params
        x = self.x
        return (cylinder.tension.py_func(x[P11], x[P12], P), cylinder.tension.py_func(x[P21], x[P22], P))

    def energy(self) -> float:
        """Kinetic + gas internal (P V / (k - 1)) + gravitational energy, J.

        Conserved when valves are shut without leak, gas is adiabatic (alpha = 1.4) and no
        contact or end stop is touched; otherwise its change is the work of those.
        """
        P = self.params
        gas = sum(cylinder.gas_energy.py_func(self.x[P11 + k], V, P) for k, V in enumerate(self.volumes()))
        return 0.5 * P.J_c * self.x[DQ] ** 2 + gas + P.gml * math.sin(self.x[Q])

    # --- environment ------------------------------------------------------------------------
    @property
    def contact(self) -> Contact | None:
        if self.env[ENV_CONTACT] == 0.0:
            return None
        return Contact(float(self.env[ENV_QC]), float(self.env[ENV_KC]), float(self.env[ENV_DC]))

    def set_contact(self, angle: float, stiffness: float | None = None, damping: float | None = None) -> None:
        """Place (or move) the contact: the link is blocked below `angle` rad."""
        self.env[ENV_QC] = angle
        if stiffness is not None:
            self.env[ENV_KC] = stiffness
        if damping is not None:
            self.env[ENV_DC] = damping
        self.env[ENV_CONTACT] = 1.0

    def remove_contact(self) -> None:
        self.env[ENV_CONTACT] = 0.0

    def set_external_torque(self, tau: float) -> None:
        """An extra torque on the joint (N m, positive accelerates q positively), held until changed."""
        self.env[ENV_TAU] = tau

    def lock(self, locked: bool = True) -> None:
        """Hold the joint still (a clamped link); the pneumatics keep running."""
        self.env[ENV_LOCKED] = 1.0 if locked else 0.0
        if locked:
            self.x[DQ] = 0.0

    # --- time -------------------------------------------------------------------------------
    def advance(self, u1: float, u2: float, duration: float) -> None:
        """Hold valve voltages u1, u2 for `duration` s of simulated time."""
        if self._diverged:
            raise PlantDivergedError(self._diverged)
        for name, u in (("u1", u1), ("u2", u2)):
            if not math.isfinite(u):
                raise PlantDivergedError(f"SIL plant: valve voltage {name} is {u} at t = {self.t:.6f} s")
        if duration < 0:
            raise ValueError(f"duration must be >= 0 (got {duration})")
        # the entry point takes exactly float64 (see _warm_up)
        u1 = float(u1)
        u2 = float(u2)
        n, rest = self._steps(duration)
        if n <= 0 and rest == 0.0:
            return
        # one compiled call per advance, the shorter last step included (rk4)
        done, bad = self._rk4(self.x, u1, u2, self.env, self._pv, self.h, n, rest, self._scratch)
        self._advanced(n, rest, done, bad)

    def _steps(self, duration: float) -> tuple[int, float]:
        """Whole RK4 steps in `duration`, and the shorter last step (0.0 if none)."""
        h = self.h
        n = int(duration / h + 1e-9)
        rest = duration - n * h
        if rest <= 1e-9 * h:
            rest = 0.0
        return n, rest

    def _advanced(self, n: int, rest: float, done: int, bad: int) -> None:
        self.t += min(done, n) * self.h
        if done > n:
            self.t += rest
        if bad >= 0:
            name = STATE_NAMES[bad]
            self._diverged = (f"SIL plant diverged at t = {self.t:.6f} s: {name} = {self.x[bad]:.6g} "
                              f"({_bound_text(name, self.params)})")
            raise PlantDivergedError(self._diverged)

    def advance_and_measure(self, u1: float, u2: float, duration: float, out: SensorSample) -> SensorSample:
        """`advance(u1, u2, duration)` then `measure(out)`, the same results in one compiled
        call: the sil driver's read. duration > 0; u1, u2 floats (the entry point takes
        nothing else)."""
        if self._diverged:
            raise PlantDivergedError(self._diverged)
        st = self._steps_of.get(duration)
        if st is None:  # the driver asks for a few durations only (whole periods)
            n, rest = self._steps(duration)
            if duration < 0 or (n, rest) == (0, 0.0):
                raise ValueError(f"duration must be > 0 (got {duration})")
            st = self._steps_of[duration] = (n, rest, n * self.h)
        n, rest, nh = st
        sm = self.sensor_model
        if sm.row >= sensors.BLOCK:
            sm.refill()
        done, bad, p11, p12, p21, p22, x1, x2 = self._read(
            self.x, u1, u2, self.env, self._pv, self.h, n, rest, self._scratch, sm.noise, sm.row, sm.consts,
            self.params.r)
        if bad != -1:
            if bad >= 0:
                self._advanced(n, rest, done, bad)  # raises
            u, v = ("u1", u1) if bad == -2 else ("u2", u2)
            raise PlantDivergedError(f"SIL plant: valve voltage {u} is {v} at t = {self.t:.6f} s")
        # all steps done: what _advanced adds, written out (this runs every cycle)
        self.t += nh
        if rest > 0.0:
            self.t += rest
        sm.row += 1
        out.p11 = p11
        out.p12 = p12
        out.p21 = p21
        out.p22 = p22
        out.x1 = x1
        out.x2 = x2
        self._seq += 1
        out.index = self._seq
        out.t_ns = round(self.t * 1e9)
        out.valid = ALL_VALID
        out.status = SensorStatus.OK
        return out

    # --- outputs ----------------------------------------------------------------------------
    def measure(self, out: SensorSample) -> SensorSample:
        """Fill `out` with the sample the sensors give now (next sample index; t_ns is the
        simulated time in ns)."""
        p11, p12, p21, p22 = self.x[P11:P22 + 1].tolist()
        rq = self.params.r * float(self.x[Q])  # q r = -x_p1 = x_p2, inlined: this runs every cycle
        self._seq += 1
        return self.sensor_model.measure(round(self.t * 1e9), self._seq, p11, p12, p21, p22, -rq, rq, out)

    def sensors(self) -> SensorSample:
        """The sensor sample a driver would read now (a new object)."""
        return self.measure(SensorSample())

    def truth(self, out: GroundTruth | None = None) -> GroundTruth:
        """Ground truth now: tensions, motor torque, environment torques, contact flag."""
        # one compiled call through its entry point: this runs every cycle, and the equations'
        # py_func on Python floats cost more, a dispatched compiled call more still
        # (docs/design.md, "The sil driver's read")
        out = out or GroundTruth()
        (out.q, out.dq, out.F_t1, out.F_t2, out.tau_m, out.tau_contact, out.tau_env, out.contact,
         out.slack) = self._truth(self.x, self.env, self._pv)
        out.t = self.t
        return out


def _bound_text(name: str, P: ModelParams) -> str:
    if name.startswith("p"):
        return f"a chamber pressure must stay in (0, {P_BOUND_FACTOR * P.P_sup:.3g}] Pa"
    if name == "q":
        return f"the stroke allows |q| <= {P.q_limit:.3f} rad"
    return "must stay finite"
