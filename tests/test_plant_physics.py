"""Physics of the simulated plant: conservation laws, source bounds, statics, F = m a, contact.

Expected values come from the physics (geometry from the config's diameters, tension (2),
ideal gas, energy), computed here, not from the plant's own helper functions, except where
a helper's output is itself the thing under test (plant.energy()).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.model import joint
from hal.model.dynamics import chamber_pressure_rates, derivatives
from hal.model.flat import flatten
from hal.model.params import PlantConfig
from hal.sil.plant import initial_pressures

# valves exactly closed: no centre leak, so at 5 V with the spool at 0 every path has zero area
SEALED = {"valve": {"leak_fraction": 0.0}}
# ... and nothing else that exchanges energy: no gravity, adiabatic gas for every process
CONSERVATIVE = {"valve": {"leak_fraction": 0.0}, "link": {"gravity": 0.0},
                "gas": {"alpha": 1.4, "alpha_in": 1.4, "alpha_out": 1.4}}


class Geometry:
    """The rig's geometry and statics from the config's raw numbers (diameters, stroke, ...)."""

    def __init__(self, cfg: PlantConfig):
        cy, lk = cfg.cylinder, cfg.link
        self.A1 = math.pi * cy.bore ** 2 / 4
        self.Ar = math.pi * cy.rod ** 2 / 4
        self.A2 = self.A1 - self.Ar
        self.L, self.V0, self.r = cy.stroke, cy.dead_volume, lk.pulley_radius
        self.J_c = lk.inertia + 2 * cy.piston_mass * lk.pulley_radius ** 2  # pistons move r q
        self.mgl = lk.mass * lk.gravity * lk.com_distance
        self.p_atm, self.p_sup = cfg.gas.p_atm, cfg.gas.p_supply
        self.kappa = cfg.gas.kappa
        self.R, self.T = cfg.gas.gas_constant, cfg.gas.temperature

    def volumes(self, q):
        """V11, V12, V21, V22: piston 1 at x = -r q, piston 2 at x = +r q; bore grows with x."""
        out = []
        for x in (-self.r * q, self.r * q):
            out += [self.V0 + self.A1 * (self.L / 2 + x), self.V0 + self.A2 * (self.L / 2 - x)]
        return out

    def tension(self, p_bore, p_rod):
        """(2): the rod-side pressure pulls the tendon, the bore side pushes, atmosphere on the rod."""
        return -p_bore * self.A1 + p_rod * self.A2 + self.p_atm * self.Ar

    def motor_torque(self, p):
        return self.r * (self.tension(p[0], p[1]) - self.tension(p[2], p[3]))


def pressures(plant):
    s = plant.state
    return [s.p11, s.p12, s.p21, s.p22]


# --- 2. closed valves, adiabatic gas: a conservative oscillator ----------------------------


def test_closed_adiabatic_joint_conserves_mass_entropy_and_energy(make_plant, make_plant_config):
    cfg = make_plant_config(**CONSERVATIVE)
    g = Geometry(cfg)
    plant = make_plant(plant=CONSERVATIVE)
    P = plant.params
    # the default start (q = 0, both tendons at the same pretension, no gravity) is the pneumatic
    # equilibrium; displace the joint to q0 adiabatically (p V^k constant per chamber), so the
    # gas springs push it back and it oscillates about q = 0 between about +-q0
    q0 = 0.3
    p_eq = pressures(plant)
    assert g.motor_torque(p_eq) == pytest.approx(0.0, abs=1e-12)
    V_eq, V_0 = g.volumes(0.0), g.volumes(q0)
    p_0 = [p * (Ve / V) ** g.kappa for p, Ve, V in zip(p_eq, V_eq, V_0)]
    plant.set_state(q=q0, dq=0.0, p11=p_0[0], p12=p_0[1], p21=p_0[2], p22=p_0[3])
    assert plant.volumes() == pytest.approx(V_0, rel=1e-12)
    assert g.motor_torque(p_0) < -0.1  # a real restoring torque, N m (about 0.3 rad x 0.9 N m/rad)

    # plant.energy() against the definition: kinetic + sum P V/(k-1) + potential of M g l cos q
    E0 = plant.energy()
    assert E0 == pytest.approx(sum(p * V for p, V in zip(p_0, V_0)) / (g.kappa - 1), rel=1e-12)
    m0 = plant.state.masses
    inv0 = [p * V ** g.kappa for p, V in zip(p_0, V_0)]

    qs, dE, inv_err, K = [], [], [], []
    for _ in range(3000):  # 3 s, about 25 periods of the ~8 Hz gas spring
        plant.advance(5.0, 5.0, 1e-3)
        s = plant.state
        assert s.masses == m0  # zero-area paths give exactly zero flow: masses bit-identical
        qs.append(s.q)
        dE.append(plant.energy() - E0)
        K.append(0.5 * g.J_c * s.dq ** 2)
        V = g.volumes(s.q)
        inv_err.append(max(abs(p * v ** g.kappa / i0 - 1) for p, v, i0 in zip(pressures(plant), V, inv0)))
    qs = np.array(qs)

    # it really oscillated: many sign changes, full amplitude both ways, far from the end stops
    assert np.count_nonzero(np.diff(np.sign(qs))) >= 20
    assert qs.max() > 0.9 * q0 and qs.min() < -0.9 * q0
    assert np.abs(qs).max() < P.q_stop - 0.5  # end stops engage at 1.28 rad: never touched
    assert max(K) > 0.02  # J, the energy that sloshes between gas and link

    # RK4 at h = 1e-5 s on a ~55 rad/s oscillator: local error ~(h w)^5 ~ 5e-17, so what is
    # left is rounding (measured: 4e-14 in P V^k, 1.5e-13 J in E). The bounds are ~1000x that,
    # and far below what a modelling error does: a piston-motion alpha other than k, a volume
    # rate with the wrong area or sign, or an energy() whose inertia differs from the dynamics'
    # shows up at the scale of K (~0.04 J) and of the p V^k swing (~1e-2)
    print(f"max |p V^k drift| {max(inv_err):.1e}, max |E - E0| {max(map(abs, dE)):.1e} J "
          f"of E0 {E0:.3f} J, K_max {max(K):.4f} J")
    assert max(inv_err) < 1e-9
    assert max(map(abs, dE)) < 1e-10 * E0
    # no numerical damping either: the amplitude in the last half second is the initial one
    assert np.abs(qs[-500:]).max() == pytest.approx(q0, rel=1e-3)


# --- 3. a chamber never passes the pressure of its source ----------------------------------


@pytest.mark.parametrize("u", [0.0, 2.5, 7.5, 10.0])
def test_flow_stops_at_supply_and_atmosphere(u, make_plant):
    plant = make_plant()
    plant.lock()
    P = plant.params
    lo, hi = np.inf, -np.inf
    for _ in range(200):  # 0.2 s; a chamber fills in ~7 ms, the linear branch then closes in ~0.1 ms
        plant.advance(u, u, 1e-3)
        p = pressures(plant)
        lo, hi = min(lo, *p), max(hi, *p)
    # on the linear branch of Psi the approach is exponential with rate ~1.2e4 1/s, i.e.
    # h c ~ 0.12 per step, where RK4 decays monotonically: no overshoot at all. 1 Pa
    # (1.4e-6 of supply) is the allowance for rounding
    assert lo > P.P_atm - 1.0 and hi < P.P_sup + 1.0
    assert plant.state.q == 0.0 and plant.state.dq == 0.0  # locked
    p11, p12, p21, p22 = pressures(plant)
    # u > 5 V fills the rod side and vents the bore side; u < 5 V the reverse. Both endpoints
    # are reached to within 1 Pa, not just approached
    fill, vent = (p12, p22), (p11, p21)
    if u < 5.0:
        fill, vent = vent, fill
    assert fill == pytest.approx((P.P_sup, P.P_sup), abs=1.0)
    assert vent == pytest.approx((P.P_atm, P.P_atm), abs=1.0)


def test_flow_from_extreme_start_does_not_overshoot(make_plant):
    # start a hair from the source pressures, where the flow function is steepest: the chamber
    # to be filled 10 Pa below supply, the one to be vented 10 Pa above atmosphere
    plant = make_plant()
    plant.lock()
    P = plant.params
    plant.set_state(p11=P.P_atm + 10.0, p12=P.P_sup - 10.0, p21=P.P_sup - 10.0, p22=P.P_atm + 10.0)
    for _ in range(2000):
        plant.advance(10.0, 0.0, 1e-5)  # check every single step
        p11, p12, p21, p22 = pressures(plant)
        assert P.P_atm - 1e-6 <= p11 and p12 <= P.P_sup + 1e-6
        assert P.P_atm - 1e-6 <= p22 and p21 <= P.P_sup + 1e-6


def test_centre_leak_settles_between_atmosphere_and_supply(make_plant, params):
    # at 5 V with the centre leak every path has the same small area, so each chamber settles
    # where inflow from supply balances outflow to atmosphere with (3)'s weights:
    #   alpha_in Psi(p/P_sup) P_sup = alpha_out Psi(P_atm/p) p,
    # the same for bore and rod side (independent of the volume). Solved here by bisection with
    # the textbook flow function
    P = params
    k = P.kappa

    def psi(r):
        if r <= P.r_crit:
            return P.C1
        rr = min(r, P.r_lin)
        sub = P.C2 * rr ** (1 / k) * math.sqrt(1 - rr ** ((k - 1) / k))
        return sub if r <= P.r_lin else sub * (1 - r) / (1 - P.r_lin)

    lo, hi = P.P_atm, P.P_sup
    for _ in range(100):
        m = 0.5 * (lo + hi)
        if P.alpha_in * psi(m / P.P_sup) * P.P_sup > P.alpha_out * psi(P.P_atm / m) * m:
            lo = m
        else:
            hi = m
    p_leak = 0.5 * (lo + hi)
    assert P.P_atm < p_leak < P.P_sup

    plant = make_plant()
    plant.lock()
    for _ in range(25):  # the leak is 1.5 % of the area: settles in ~2 s
        plant.advance(5.0, 5.0, 0.1)
        assert all(P.P_atm - 1.0 < p < P.P_sup + 1.0 for p in pressures(plant))
    # the fast Psi differs from the definition by < 1e-7 relative near the equilibrium
    # ratio, which moves the balance by ~0.01 Pa (measured 2e-3 Pa); 0.5 Pa also covers what is
    # left of the transient (its time constant is ~0.12 s: 20 of them have passed)
    print(f"leak equilibrium {p_leak:.1f} Pa; plant {pressures(plant)}")
    assert pressures(plant) == pytest.approx([p_leak] * 4, abs=0.5)


# --- 4. statics and F = m a ----------------------------------------------------------------


Q0 = 0.2  # rad, the angle held


@pytest.fixture
def held_plant(make_plant, make_plant_config, make_params):
    """A sealed plant (no leak) at Q0 with pressures that hold it against gravity."""
    g = Geometry(make_plant_config(**SEALED))
    p = initial_pressures(make_params(**SEALED), Q0, 15.0, 2.0e5)
    # the helper's pressures checked with our own arithmetic from (2): both tendons at the
    # pretension +- the share of gravity, and r (F1 - F2) = M g l cos q
    F1, F2 = g.tension(p[0], p[1]), g.tension(p[2], p[3])
    assert F1 + F2 == pytest.approx(30.0, rel=1e-12)
    assert g.r * (F1 - F2) == pytest.approx(g.mgl * math.cos(Q0), rel=1e-12)
    assert g.mgl == pytest.approx(0.10 * 9.80665 * 0.05, rel=1e-12)
    plant = make_plant(plant=SEALED, initial={"q": Q0, "pressures": p})
    return plant, g, p


def test_static_equilibrium_holds(held_plant):
    plant, g, p = held_plant
    plant.advance(5.0, 5.0, 0.1)
    # the torque balance is exact to rounding (~1e-17 N m); over 0.1 s that moves the link by
    # ~1e-17 / J_c * t^2 ~ 1e-16 rad. The bounds are far below the 1e-3 rad/s a 1 Pa error
    # would give in 0.1 s (see the next test)
    assert abs(plant.state.q - Q0) < 1e-12
    assert abs(plant.state.dq) < 1e-10
    assert pressures(plant) == pytest.approx(p, rel=1e-12)  # sealed and motionless: nothing changes


@pytest.mark.parametrize("chamber, dp", [("p12", 1000.0), ("p12", -1000.0), ("p21", 1000.0), ("p22", 500.0)])
def test_pressure_error_accelerates_link_as_f_equals_ma(held_plant, chamber, dp):
    plant, g, p = held_plant
    idx = ("p11", "p12", "p21", "p22").index(chamber)
    p_wrong = list(p)
    p_wrong[idx] += dp
    tau = g.motor_torque(p_wrong) - g.mgl * math.cos(Q0)  # imbalance, N m
    # sign from (2): rod side of cylinder 1 (p12) pulls q up, bore side of cylinder 2 (p21)
    # slackens tendon 2, which also lets q go up; rod side of cylinder 2 (p22) pulls q down
    expect_sign = {"p12": 1.0, "p21": 1.0, "p22": -1.0}[chamber] * math.copysign(1.0, dp)
    assert math.copysign(1.0, tau) == expect_sign
    assert abs(tau) == pytest.approx(g.r * (g.A2 if chamber != "p21" else g.A1) * abs(dp), rel=1e-6)

    plant.set_state(**{chamber: p_wrong[idx]})
    t = 1e-3
    plant.advance(5.0, 5.0, t)
    a = tau / g.J_c  # rad/s^2
    # the gas springs (~0.8 N m/rad, w ~ 50 rad/s) start to resist as soon as q moves:
    # dq = a sin(w t)/w = a t (1 - (w t)^2/6 ...), a 4e-4 shortfall at t = 1 ms. Allow 2e-3,
    # which a wrong J_c (the pistons' 2 M_p r^2 is 3 %) or a wrong area would exceed
    dq, dq_expect = plant.state.dq, a * t
    assert dq == pytest.approx(dq_expect, rel=2e-3)
    assert abs(dq) <= abs(dq_expect)  # the spring can only slow it
    assert plant.state.q - Q0 == pytest.approx(0.5 * a * t * t, rel=2e-3)


# --- 5. contact ----------------------------------------------------------------------------


@pytest.mark.parametrize("fn", [joint.contact_torque, joint.contact_torque.py_func], ids=["jit", "py"])
def test_contact_torque_law(fn):
    qc, k, d = -0.01, 50.0, 50.0
    # penetrating and moving further in: spring plus damper on the penetration and its rate
    # (pen = qc - q, d pen/dt = -dq)
    assert fn(-0.012, -0.01, qc, k, d) == pytest.approx(k * 0.002 + d * 0.01, rel=1e-12)
    assert fn(-0.012, 0.0, qc, k, d) == pytest.approx(k * 0.002, rel=1e-12)
    # penetrating, moving out slowly: the spring still wins
    assert fn(-0.012, 0.001, qc, k, d) == pytest.approx(k * 0.002 - d * 0.001, rel=1e-12)
    # not penetrating: nothing, however fast the link moves
    for dq in (-10.0, 0.0, 10.0):
        assert fn(-0.009, dq, qc, k, d) == 0.0
        assert fn(0.5, dq, qc, k, d) == 0.0
    assert fn(qc, -10.0, qc, k, d) == 0.0  # touching but not in
    # slightly in but leaving fast: the damper would pull; a contact cannot, so 0, not negative
    assert fn(qc - 1e-4, 1.0, qc, k, d) == 0.0
    rng = np.random.default_rng(1)
    for q, dq in zip(rng.uniform(-0.1, 0.05, 500), rng.uniform(-5, 5, 500)):
        assert fn(q, dq, qc, k, d) >= 0.0


def test_end_stops_push_back_only(params):
    P = params
    f = joint.end_stop_torque.py_func
    assert f(0.0, 5.0, P) == 0.0 and f(P.q_stop - 1e-6, 5.0, P) == 0.0
    assert f(P.q_stop + 0.01, 0.0, P) == pytest.approx(-P.k_stop * 0.01)
    assert f(-P.q_stop - 0.01, 0.0, P) == pytest.approx(P.k_stop * 0.01)
    assert f(P.q_stop + 1e-4, -5.0, P) == 0.0  # leaving the stop fast: no pull
    assert f(-P.q_stop - 1e-4, 5.0, P) == 0.0


QC = math.radians(-0.57)  # the paper's contact angle
PRESS_DOWN = (5.1, 10.0)  # tendon 2 at full tension, tendon 1 partly vented: a moderate torque down


def settle_on_contact(plant, seconds):
    for _ in range(int(seconds / 0.5)):
        plant.advance(*PRESS_DOWN, 0.5)
    return plant.truth()


def check_resting(plant, tr, qc, k_c, d_c):
    P = plant.params
    g_torque = P.gml * math.cos(tr.q)
    # at rest: contact torque balances motor torque and gravity, i.e. J_c q'' = 0. The residual
    # is J_c times the slow creep's deceleration (~1e-8 N m measured); 1e-5 N m is 0.004 % of it
    assert tr.tau_m < -0.1  # the motor really pushes the link down, N m
    assert tr.contact and tr.tau_contact > 0
    assert tr.tau_contact == pytest.approx(-(tr.tau_m - g_torque), abs=1e-5)
    assert tr.tau_env == pytest.approx(tr.tau_contact, abs=1e-12)  # no end stop, no applied torque
    assert abs(tr.dq) < 5e-4
    # the law: k_c pen - d_c dq, the damper term being tiny now
    pen = qc - tr.q
    assert tr.tau_contact == pytest.approx(k_c * pen - d_c * tr.dq, rel=1e-9)
    # stops near the contact: 0.27 N m / 50 N m/rad ~ 5e-3 rad in
    assert 0 < pen < 0.02
    assert not tr.slack  # both tendons taut: a physical operating point
    return pen


def test_link_driven_onto_contact_rests_there(make_plant):
    plant = make_plant(contact={"enabled": True, "angle_deg": -0.57})
    assert plant.contact.angle == pytest.approx(QC)
    tr = settle_on_contact(plant, 6.0)  # d_c / k_c = 1 s: the slow pole of the paper's contact
    check_resting(plant, tr, QC, 50.0, 50.0)
    print(f"rest: q {tr.q:.5f} rad, tau_m {tr.tau_m:.4f}, tau_contact {tr.tau_contact:.4f} N m")

    # take the contact away: nothing holds the link and it moves on down
    plant.remove_contact()
    assert plant.contact is None
    plant.advance(*PRESS_DOWN, 0.02)
    tr = plant.truth()
    assert tr.q < QC - 0.1 and tr.dq < -1.0
    assert tr.tau_contact == 0.0 and not tr.contact


def test_contact_moved_while_running(make_plant):
    plant = make_plant()
    assert plant.contact is None  # sil default: no contact at start
    plant.set_contact(QC, damping=5.0)  # softer damper: settles in ~1 s instead of ~5 s
    pen0 = check_resting(plant, settle_on_contact(plant, 3.0), QC, 50.0, 5.0)
    # move it: the link is pushed up with it, or follows it down, and rests at the same
    # penetration (with open valves the pressures and hence tau_m settle to values that do
    # not depend on the angle; only cos q changes a little, 0.5 % of the gravity torque)
    for qc in (QC + 0.1, QC - 0.1):
        plant.set_contact(qc)
        assert plant.contact.angle == qc and plant.contact.damping == 5.0
        tr = settle_on_contact(plant, 3.0)
        pen = check_resting(plant, tr, qc, 50.0, 5.0)
        assert pen == pytest.approx(pen0, rel=0.02)


# --- 6. how fast a chamber fills and vents ------------------------------------------------


def test_chamber_fill_and_vent_times(make_plant, make_plant_config):
    cfg = make_plant_config()
    g = Geometry(cfg)
    plant = make_plant()
    plant.lock()
    P = plant.params
    # cylinder 1: rod side from atmosphere, bore side from supply; u1 = 10 V fills the rod side
    # and vents the bore side through the fully open valve (the spool still has to get there)
    plant.set_state(p11=P.P_sup, p12=P.P_atm)
    p_fill = 0.9 * P.P_sup
    p_vent = P.P_atm + 0.1 * (P.P_sup - P.P_atm)
    t_fill = t_vent = None
    while plant.t < 0.05 and (t_fill is None or t_vent is None):
        plant.advance(10.0, 5.0, 1e-5)
        if t_fill is None and plant.state.p12 >= p_fill:
            t_fill = plant.t
        if t_vent is None and plant.state.p11 <= p_vent:
            t_vent = plant.t
    assert t_fill is not None and t_vent is not None

    # lower bounds that no valve can beat: the mass flow is at most the choked flow at full area,
    #   m_max = c_f A_max P_u sqrt(k/(R T)) (2/(k+1))^((k+1)/(2(k-1))),
    # so filling (alpha_in) a rigid chamber raises p at most at R T alpha_in m_max / V, and
    # venting (alpha_out) lowers it at most at rate c p, c = R T alpha_out m_max(p) / (p V)
    k, R, T = g.kappa, g.R, g.T
    cfA = cfg.valve.discharge_coefficient * cfg.valve.area_max
    choke = math.sqrt(k / (R * T)) * (2 / (k + 1)) ** ((k + 1) / (2 * (k - 1)))
    V11, V12, _, _ = g.volumes(0.0)
    t_fill_min = (p_fill - P.P_atm) * V12 / (R * T * cfg.gas.alpha_in * cfA * P.P_sup * choke)
    c = R * T * cfg.gas.alpha_out * cfA * choke / V11
    t_vent_min = math.log(P.P_sup / p_vent) / c
    print(f"fill to 90 % of supply: {t_fill * 1e3:.2f} ms (choked bound {t_fill_min * 1e3:.2f} ms); "
          f"vent 90 % of the way to atmosphere: {t_vent * 1e3:.2f} ms (bound {t_vent_min * 1e3:.2f} ms)")
    assert t_fill_min < t_fill < 30e-3
    assert t_vent_min < t_vent < 30e-3
    # a MPYE-class valve on a few cm^3 fills in a few ms, the spool (100 Hz) costing ~2 ms of it
    assert 1e-3 < t_fill and 1e-3 < t_vent
    assert t_fill < t_vent  # filling works against the higher supply pressure and alpha_in > alpha_out


# --- the compiled integrator runs the equations as they are written now -------------------


def test_compiled_plant_matches_the_model_source(make_plant, monkeypatch):
    """One compiled RK4 step against classical RK4 written here over the plain-Python model.

    numba's on-disk cache (cache=True) is invalidated only by changes to the file of the
    cached function itself. rk4 and the derivative live in dynamics.py but inline the
    equations of gas.py, valve.py, joint.py and cylinder.py, so after an edit there the plant
    silently keeps integrating the old physics. This test notices: the reference path calls
    the dynamics functions as plain Python, whose callees in the other modules are compiled
    (and cached) from their own, current, files.
    """
    from hal.model import dynamics

    plant = make_plant(contact={"enabled": True, "angle": -0.05})
    P = plant.params
    for name, obj in list(vars(dynamics).items()):
        if name != "rk4" and hasattr(obj, "py_func"):
            monkeypatch.setattr(dynamics, name, obj.py_func)
    f = dynamics.derivatives  # plain Python now

    def rk4_reference(x, u1, u2, env, h):
        k = [np.zeros_like(x) for _ in range(4)]
        f(x, u1, u2, env, P, k[0])
        f(x + 0.5 * h * k[0], u1, u2, env, P, k[1])
        f(x + 0.5 * h * k[1], u1, u2, env, P, k[2])
        f(x + h * k[2], u1, u2, env, P, k[3])
        return x + h / 6.0 * (k[0] + 2 * k[1] + 2 * k[2] + k[3])

    def check(u1, u2):
        x = plant.x.copy()
        ref = rk4_reference(x, u1, u2, plant.env, 1e-4)
        got = x.copy()
        dynamics.rk4(got, u1, u2, plant.env, flatten(P), 1e-4, 1, 0.0, dynamics.new_scratch())
        # the compiled code uses fastmath (reassociation, FMA): ~1e-16 relative per operation,
        # on terms of the size of the state's typical magnitudes (an increment can be a tiny
        # difference of large terms, e.g. a spool at its command). A changed equation (sign,
        # factor, branch) moves the increment by far more than 1e-9 of itself
        typical = np.array([1.0, 1.0] + [1e5] * 4 + [1.0, P.w_spool] * 2 + [1e-5] * 4)
        tol = 1e-9 * np.abs(ref - x) + 1e-13 * (typical + np.abs(x))
        assert np.all(np.abs(got - ref) <= tol), (
            f"compiled plant differs from the model source at u = ({u1}, {u2}): "
            f"{dict(zip(dynamics.STATE_NAMES, got - ref))}; stale numba cache? "
            f"(the cache is keyed by a hash of hal/model/*.py: see hal/model/jit.py)")

    plant.advance(7.0, 3.0, 0.01)  # spools moving, flows in both directions, link moving up
    check(7.0, 3.0)
    plant.set_state(q=-0.06, dq=-0.5, xs1=0.01, xs2=-0.02)  # pressing into the contact
    check(5.02, 4.9)  # spools inside the leak overlap
    plant.set_state(q=P.q_stop + 0.005, dq=0.3)  # in the upper end stop
    plant.set_external_torque(0.05)
    check(2.0, 9.0)
    plant.lock()
    check(10.0, 0.0)


def test_chamber_pressure_rates_are_the_derivatives_own(params):
    """chamber_pressure_rates (for the watchdog's model residual) is exactly the derivative's pressure
    entries: one model, not a second copy."""
    x = np.zeros(14)
    x[0], x[1], x[2:6] = 0.2, 1.5, [2.5e5, 4.1e5, 3.3e5, 2.2e5]
    x[6], x[8] = 0.4, -0.7
    out = np.zeros(14)
    derivatives(x, 5.0, 5.0, np.zeros(6), params, out)
    xp1, xp2, v1, v2 = -params.r * x[0], params.r * x[0], -params.r * x[1], params.r * x[1]
    got = chamber_pressure_rates(*x[2:6], xp1, xp2, v1, v2, x[6], x[8], params)
    # the same equations compiled in two places: equal to the rounding of fastmath's contractions
    np.testing.assert_allclose(got, out[2:6], rtol=1e-13, atol=0)
