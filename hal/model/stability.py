"""Is the plant's classical RK4 stable at its step? Bounds on the stiffest eigenvalues.

Classical RK4 is stable for h lambda inside |1 + z + z^2/2 + z^3/6 + z^4/24| <= 1. That region
reaches 2.785 along the negative real axis, 2.83 along the imaginary axis, and at least 2.62
in every direction of the left half-plane (computed). `RK4_LIMIT` = 2.5 keeps a margin below
that for the couplings the bounds below leave out.

Three groups of fast dynamics, each bounded from above, worst case over the state space:

- spool: x'' = w^2 (x_cmd - x) - 2 zeta w x' has |lambda| = w for zeta <= 1 and
  w (zeta + sqrt(zeta^2 - 1)) for an overdamped spool.
- chamber pressure at dead volume: p' = R T / V (alpha_in m_in - alpha_out m_out) with
  m = c_f A P_u Psi(P_d / P_u) / sqrt(T). Near a chamber's source pressure, d p'/d p is
  R sqrt(T) alpha c_f A |dPsi/dr| / V (inflow), and for outflow c_f A (Psi - r Psi') / sqrt(T)
  times R T alpha_out / V. With every path's area at most c_f A_max (1 + leak), V >= V0 and
  Psi <= C1: |lambda| <= R sqrt(T) max(alpha_in, alpha_out) c_f A_max (1 + leak) (C1 + S) / V0,
  where S = max |dPsi/dr| is the slope of the linearised branch above `flow_linear_above`.
- joint: J_c q'' = -k q - d q' with k = k_stop + k_c + k_gas + |dg/dq|, d = d_stop + d_c, where
  k_gas = 2 r^2 alpha P_sup (A1^2 + A2^2) / V0 is the stiffness of the gas springs at supply
  with the pistons at the stroke end, and |dg/dq| <= M_j g l_CM. End stop and contact are
  summed (both can touch at once). |lambda| = (d + sqrt(d^2 - 4 J_c k)) / (2 J_c) when
  overdamped, else sqrt(k / J_c).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.model.params import ModelParams

RK4_LIMIT = 2.5


@dataclass(frozen=True)
class Mode:
    name: str  # what it is, for a message
    lam: float  # bound on |lambda|, 1/s
    detail: str  # the arithmetic
    locs: tuple  # config fields (relative to the root) that set it, the most likely culprit first
    fix: str  # what else than a shorter step would help


_SLOPE: dict[tuple[float, float, float], float] = {}


def _psi_slope(P: ModelParams) -> float:
    """max |dPsi/dr| over [0, 1]: the linear branch's slope, or the subsonic branch's if steeper
    (memoised per gas and linear branch, like the fit of Psi)."""
    key = (P.kappa, P.R, P.r_lin)
    if key not in _SLOPE:
        if len(_SLOPE) >= 64:
            _SLOPE.clear()
        _SLOPE[key] = _steepest_psi(P)
    return _SLOPE[key]


def _steepest_psi(P: ModelParams) -> float:
    from hal.model.gas import psi_exact

    f = psi_exact.py_func
    n = 400
    lo, hi = P.r_crit, P.r_lin
    rs = [lo + (hi - lo) * i / n for i in range(n + 1)]
    ys = [f(r, P) for r in rs]
    steepest = max(abs(ys[i + 1] - ys[i]) / (rs[i + 1] - rs[i]) for i in range(n))
    return max(P.psi_lin_slope, steepest)


def modes(P: ModelParams, k_contact: float, d_contact: float) -> list[Mode]:
    """Bounds on the plant's fastest eigenvalues (see the module docstring)."""
    out = []
    w, z = P.w_spool, P.z_spool
    lam = w * (z + math.sqrt(z * z - 1.0)) if z > 1.0 else w
    out.append(Mode("the valve spool", lam, f"2 pi x {w / 2 / math.pi:g} Hz"
                    + (f" x (zeta + sqrt(zeta^2 - 1)) at zeta {z:g}" if z > 1.0 else ""),
                    (("plant", "valve", "spool_frequency"), ("plant", "valve", "spool_damping")),
                    "a slower spool"))
    a = max(P.alpha_in, P.alpha_out)
    S = _psi_slope(P)
    area = P.cfA_max * (1.0 + P.leak)
    lam = P.R * math.sqrt(P.T) * a * area * (P.C1 + S) / P.V0
    out.append(Mode("the chamber pressure at dead volume", lam,
                    f"R sqrt(T) alpha c_f A_max (1 + leak) (C1 + |dPsi/dr|) / V0 = {P.R:g} x {math.sqrt(P.T):.4g} x "
                    f"{a:g} x {area:.4g} m2 x {P.C1 + S:.4g} / {P.V0:.4g} m3",
                    (("plant", "cylinder", "dead_volume"), ("plant", "valve", "area_max"),
                     ("plant", "valve", "flow_linear_above"), ("plant", "valve", "discharge_coefficient")),
                    "a larger dead volume, a smaller valve or a lower flow_linear_above"))
    k_gas = 2.0 * P.r ** 2 * P.alpha * P.P_sup * (P.A1 ** 2 + P.A2 ** 2) / P.V0
    k = P.k_stop + k_contact + k_gas + P.gml
    d = P.d_stop + d_contact
    J = P.J_c
    disc = d * d - 4.0 * J * k
    if disc >= 0.0:
        lam = (d + math.sqrt(disc)) / (2.0 * J)
        detail = (f"(d + sqrt(d^2 - 4 J_c k)) / (2 J_c) with d = d_stop + d_c = {P.d_stop:g} + {d_contact:g} "
                  f"N m s/rad, k = {k:.4g} N m/rad, J_c = {J:.4g} kg m2")
        culprits = [("sil", "contact", "damping"), ("plant", "end_stop", "damping")]
        if P.d_stop > d_contact:
            culprits.reverse()
    else:
        lam = math.sqrt(k / J)
        detail = (f"sqrt(k / J_c) with k = k_stop + k_c + k_gas = {P.k_stop:g} + {k_contact:g} + {k_gas:.3g} "
                  f"N m/rad, J_c = {J:.4g} kg m2")
        culprits = [("sil", "contact", "stiffness"), ("plant", "end_stop", "stiffness")]
        if P.k_stop > k_contact:
            culprits.reverse()
    out.append(Mode("the joint on its end stop and contact", lam, detail,
                    (*culprits, ("plant", "link", "inertia")),
                    "a softer or less damped contact and end stop, or more inertia"))
    return out


def step_problems(P: ModelParams, h: float, k_contact: float, d_contact: float,
                  contact_locs: dict[str, tuple] | None = None) -> list[tuple[list[tuple], str]]:
    """(candidate fields, message) for every mode that RK4 at step h would not resolve.

    `contact_locs` renames the contact's fields (a scenario's environment event sets its own).
    """
    out = []
    for m in modes(P, k_contact, d_contact):
        if m.lam * h <= RK4_LIMIT:
            continue
        locs = [contact_locs.get(loc[-1], loc) if contact_locs and loc[:2] == ("sil", "contact") else loc
                for loc in m.locs]
        out.append((locs + [("sil", "step")],
                    f"the plant is not stable at its RK4 step: {m.name} has |lambda| <= {m.detail} = "
                    f"{m.lam:.3g} 1/s, and |lambda h| = {m.lam:.3g} x {h:g} s = {m.lam * h:.3g} > {RK4_LIMIT} "
                    f"(RK4 is stable up to 2.6 .. 2.8); use sil.step <= {RK4_LIMIT / m.lam:.2g} s or {m.fix}"))
    return out
