"""The whole plant as one ODE, and its classical Runge-Kutta integrator.

State vector (SI): q, dq, p11, p12, p21, p22, xs1, vs1, xs2, vs2, m11, m12, m21, m22
(pressures Pa abs; xs/vs normalised spool position and its rate; m chamber gas masses, kg,
integrated from the same flows so mass balance is checkable).

Environment vector: contact on (0/1), contact angle q_c, k_c, d_c, extra external torque,
joint locked (0/1). It is an input, so a contact can be placed, moved or removed between
two calls without recompiling or rebuilding anything.
"""

import math

import numpy as np

from hal.model.cylinder import chamber_volume_rates, chamber_volumes, piston_positions, tension
from hal.model.flat import unflatten
from hal.model.gas import chamber_flows, pressure_rate
from hal.model.jit import jit, jit_outer
from hal.model.joint import contact_torque, end_stop_torque, joint_accel
from hal.model.valve import cylinder_areas, spool_accel, spool_command

N_STATE = 14
Q, DQ, P11, P12, P21, P22, XS1, VS1, XS2, VS2, M11, M12, M21, M22 = range(N_STATE)
STATE_NAMES = ("q", "dq", "p11", "p12", "p21", "p22", "xs1", "vs1", "xs2", "vs2",
               "m11", "m12", "m21", "m22")

N_ENV = 6
ENV_CONTACT, ENV_QC, ENV_KC, ENV_DC, ENV_TAU, ENV_LOCKED = range(N_ENV)

# a pressure beyond this many times supply means the integration has diverged
P_BOUND_FACTOR = 4.0


@jit
def env_torque(q, dq, env, P):
    """Torque of everything outside the actuators: contact, end stops, applied torque."""
    t = env[ENV_TAU] + end_stop_torque(q, dq, P)
    if env[ENV_CONTACT] != 0.0:
        t += contact_torque(q, dq, env[ENV_QC], env[ENV_KC], env[ENV_DC])
    return t


@jit
def _cylinder_rates(p_b, p_r, x_p, dx_p, xs, P):
    V_b, V_r = chamber_volumes(x_p, P)
    dV_b, dV_r = chamber_volume_rates(dx_p, P)
    a_bs, a_be, a_rs, a_re = cylinder_areas(xs, P)
    mi_b, mo_b = chamber_flows(a_bs, a_be, p_b, P)
    mi_r, mo_r = chamber_flows(a_rs, a_re, p_r, P)
    return (pressure_rate(p_b, V_b, dV_b, mi_b, mo_b, P), pressure_rate(p_r, V_r, dV_r, mi_r, mo_r, P),
            mi_b - mo_b, mi_r - mo_r)


@jit_outer
def chamber_pressure_rates(p11, p12, p21, p22, xp1, xp2, dxp1, dxp2, xs1, xs2, P):
    """dp/dt of the four chambers (3)-(4), Pa/s, at given pressures, piston positions and
    velocities and spool positions: exactly the plant's equations (the same `_cylinder_rates`
    the derivative uses), for callers outside the integrator, such as the watchdog's check of
    a measured pressure change against the sign the model expects. One compiled call for all
    four: through `py_func` every nested model call would pay numba's dispatch from Python
    (docs/design.md, "Sensor plausibility", has the measurement)."""
    a, b, _, _ = _cylinder_rates(p11, p12, xp1, dxp1, xs1, P)
    c, d, _, _ = _cylinder_rates(p21, p22, xp2, dxp2, xs2, P)
    return a, b, c, d


@jit
def derivatives(x, u1, u2, env, P, out):
    """out = dx/dt for state x, valve voltages u1, u2 (held), environment env."""
    q = x[Q]
    dq = x[DQ]
    if env[ENV_LOCKED] != 0.0:
        dq = 0.0
    xp1, xp2 = piston_positions(q, P)
    dxp1, dxp2 = piston_positions(dq, P)
    out[P11], out[P12], out[M11], out[M12] = _cylinder_rates(x[P11], x[P12], xp1, dxp1, x[XS1], P)
    out[P21], out[P22], out[M21], out[M22] = _cylinder_rates(x[P21], x[P22], xp2, dxp2, x[XS2], P)
    tau_m = P.r * (tension(x[P11], x[P12], P) - tension(x[P21], x[P22], P))
    out[Q] = dq
    if env[ENV_LOCKED] != 0.0:
        out[DQ] = 0.0
    else:
        out[DQ] = joint_accel(tau_m, env_torque(q, dq, env, P), q, P)
    out[XS1] = x[VS1]
    out[VS1] = spool_accel(x[XS1], x[VS1], spool_command(u1, P), P)
    out[XS2] = x[VS2]
    out[VS2] = spool_accel(x[XS2], x[VS2], spool_command(u2, P), P)


@jit
def check_state(x, P):
    """Index of the first state variable that is not finite or physically impossible, else -1."""
    for i in range(N_STATE):
        if not math.isfinite(x[i]):
            return i
    pmax = P_BOUND_FACTOR * P.P_sup
    for i in range(P11, P22 + 1):
        if x[i] <= 0.0 or x[i] > pmax:
            return i
    if abs(x[Q]) > 1.25 * 0.5 * P.L / P.r:
        return Q
    return -1


@jit_outer
def rk4(x, u1, u2, env, pv, h, n, h_rest, scratch):
    """Advance x in place by n classical Runge-Kutta steps of h seconds, then (when h_rest > 0)
    one step of h_rest, with u1, u2 held: a whole `Plant.advance` in one call from Python.

    pv: the parameters as `hal.model.flat.flatten(P)`; a ModelParams argument would be
    converted field by field on every call (hal/model/flat.py). A duration that is not a whole number
    of steps ends with the shorter step in this same call: it used to be a second call, which
    paid that conversion again. The shorter step runs the same loop body as the others.
    scratch: (3, N_STATE) work array, so no call allocates. Returns (steps done, the shorter
    one included; index of the diverged state variable or -1); stops at the first step that
    leaves the physical domain. The four stages share one call site of `derivatives`, so it
    is inlined once, not four times.
    """
    P = unflatten(pv)
    k = scratch[0]
    acc = scratch[1]
    tmp = scratch[2]
    m = n + 1 if h_rest > 0.0 else n
    for step in range(m):
        hh = h if step < n else h_rest
        for i in range(N_STATE):
            tmp[i] = x[i]
            acc[i] = 0.0
        for stage in range(4):
            derivatives(tmp, u1, u2, env, P, k)
            w = 1.0 if stage == 0 or stage == 3 else 2.0
            c = 0.5 * hh if stage < 2 else hh
            for i in range(N_STATE):
                acc[i] += w * k[i]
                tmp[i] = x[i] + c * k[i]
        for i in range(N_STATE):
            x[i] += hh / 6.0 * acc[i]
        bad = check_state(x, P)
        if bad >= 0:
            return step + 1, bad
    return m, -1


def new_scratch() -> np.ndarray:
    return np.zeros((3, N_STATE))
