"""The gas side of the model against textbook compressible-flow formulas.

Reference values are computed here from k, R, T (isentropic nozzle flow), never by calling
the code under test twice. Both the compiled functions (what the plant runs) and their
`py_func` (what the controller calls per cycle) are checked where it matters.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.model import gas

K = 1.4
R = 287.0
T = 293.0

# textbook constants of the 1/sqrt(T) form of the flow function
R_CRIT = (2.0 / (K + 1.0)) ** (K / (K - 1.0))  # 0.528282
C1_BOOK = math.sqrt(K / R) * (2.0 / (K + 1.0)) ** ((K + 1.0) / (2.0 * (K - 1.0)))
C2_BOOK = math.sqrt(2.0 * K / (R * (K - 1.0)))


def psi_subsonic_book(r: float) -> float:
    """Subsonic isentropic flow function: sqrt(2k/(R(k-1))) sqrt(r^(2/k) - r^((k+1)/k))."""
    return C2_BOOK * math.sqrt(r ** (2.0 / K) - r ** ((K + 1.0) / K))


def both(fn):
    """The compiled function and its plain-Python twin."""
    return [pytest.param(fn, id="jit"), pytest.param(fn.py_func, id="py")]


# --- constants ---------------------------------------------------------------------------


def test_constants_match_textbook(params):
    assert params.r_crit == pytest.approx(R_CRIT, rel=1e-14)
    assert params.r_crit == pytest.approx(0.5283, abs=1e-4)  # docs/design.md, "Parameters"
    assert params.C1 == pytest.approx(C1_BOOK, rel=1e-14)
    assert params.C1 == pytest.approx(0.040418, abs=1e-6)
    assert params.C2 == pytest.approx(C2_BOOK, rel=1e-14)
    assert params.C2 == pytest.approx(0.156174, abs=1e-6)


# --- the flow function Psi ---------------------------------------------------------------


@pytest.mark.parametrize("psi", both(gas.psi) + both(gas.psi_exact))
def test_psi_choked_is_c1_and_zero_at_ratio_one(psi, params):
    # choked: the mass flow does not depend on the downstream pressure at all
    for r in (0.0, 1e-6, 0.1, 0.3, 0.5, R_CRIT * (1 - 1e-12)):
        assert psi(r, params) == params.C1
    assert psi(1.0, params) == 0.0
    assert psi(1.5, params) == 0.0  # never a negative (reversed) value from this function


@pytest.mark.parametrize("psi", both(gas.psi) + both(gas.psi_exact))
def test_psi_continuous_at_critical_ratio(psi, params):
    # dPsi/dr = 0 at r_crit (Psi has its maximum there), so across a 2e-9 step in r the value
    # changes only by O(1e-18); 1e-10 of C1 leaves room for rounding but would catch a subsonic
    # branch that does not meet C1 (e.g. a wrong C2 or a fit without the end correction, ~1e-8)
    below = psi(R_CRIT - 1e-9, params)
    above = psi(R_CRIT + 1e-9, params)
    assert below == params.C1
    assert abs(below - above) < 1e-10 * params.C1
    # and the subsonic branch really starts there: a little further up Psi has dropped
    assert psi(R_CRIT + 1e-2, params) < params.C1 - 1e-6


@pytest.mark.parametrize("psi", both(gas.psi) + both(gas.psi_exact))
def test_psi_monotone_non_increasing(psi, params):
    # more back pressure never gives more flow; the grid is dense everywhere and denser near
    # the critical ratio and in the linear branch near 1 where the pieces meet
    r = np.unique(np.concatenate([
        np.linspace(0.0, 1.0, 20001),
        np.linspace(R_CRIT - 1e-3, R_CRIT + 1e-3, 4001),
        np.linspace(params.r_lin - 1e-4, 1.0, 4001),
    ]))
    v = np.array([psi(x, params) for x in r])
    assert np.all(np.diff(v) <= 0.0), f"Psi increases at r = {r[1:][np.diff(v) > 0][:5]}"
    assert v[0] == params.C1 and v[-1] == 0.0


def test_psi_exact_is_the_textbook_subsonic_branch(params):
    # the definition itself against the isentropic formula, below the linear branch
    for r in (0.55, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99, 0.998):
        assert gas.psi_exact.py_func(r, params) == pytest.approx(psi_subsonic_book(r), rel=1e-12)
        assert gas.psi_exact(r, params) == pytest.approx(psi_subsonic_book(r), rel=1e-12)


@pytest.mark.parametrize("psi", both(gas.psi))
def test_fast_psi_matches_definition(psi, params):
    # the degree-12 fit is specified to ~1e-8 of C1 (measured 7.7e-9); 2e-8 of C1 is the bound.
    # A fit one degree lower, or in r instead of sqrt(1 - r), misses this by orders of magnitude
    r = np.linspace(R_CRIT, 1.0, 50001)
    err = np.array([psi(x, params) - gas.psi_exact.py_func(x, params) for x in r])
    worst = np.max(np.abs(err)) / params.C1
    print(f"max |psi - psi_exact| = {worst:.2e} C1")
    assert worst < 2e-8


@pytest.mark.parametrize("psi", both(gas.psi) + both(gas.psi_exact))
def test_linear_branch_is_continuous_and_reaches_zero(psi, params):
    rl = params.r_lin
    assert rl == 0.999  # config default flow_linear_above
    psi_rl = psi_subsonic_book(rl)
    # across r_lin: the slope there is about -Psi/(2 (1 - r)) ~ -1.3, so 2e-12 in r moves Psi
    # by ~3e-12; 1e-9 of C1 (4e-11) would still catch a jump from a mismatched slope or fit end
    assert abs(psi(rl - 1e-12, params) - psi(rl + 1e-12, params)) < 1e-9 * params.C1
    assert psi(rl, params) == pytest.approx(psi_rl, rel=1e-7)
    # above r_lin the straight line from (r_lin, Psi(r_lin)) to (1, 0)
    for r in (0.9992, 0.9995, 0.9999, 1.0 - 1e-9):
        assert psi(r, params) == pytest.approx(psi_rl * (1.0 - r) / (1.0 - rl), rel=1e-9)


@pytest.mark.parametrize("r_lin", [0.99, 0.9999])
def test_linear_branch_follows_config(r_lin, make_params):
    # another regularisation point refits the polynomial; still continuous at both joints and accurate
    P = make_params(valve={"flow_linear_above": r_lin})
    assert P.r_lin == r_lin
    for x in (r_lin, P.r_crit):
        assert abs(gas.psi(x - 1e-12, P) - gas.psi(x + 1e-12, P)) < 1e-9 * P.C1
    r = np.linspace(P.r_crit, 1.0, 5001)
    err = max(abs(gas.psi.py_func(x, P) - gas.psi_exact.py_func(x, P)) for x in r)
    assert err < 2e-8 * P.C1
    assert gas.psi.py_func(0.5 * (1 + r_lin), P) == pytest.approx(
        psi_subsonic_book(r_lin) * 0.5, rel=1e-6)


# --- orifice mass flow (4) ---------------------------------------------------------------

AREA = 0.8 * 2.5e-6  # c_f A of the fully open valve, m^2


@pytest.mark.parametrize("flow", both(gas.orifice_flow))
def test_orifice_flow_choked_matches_textbook(flow, params):
    # m = c_f A P_u sqrt(k/(R T)) (2/(k+1))^((k+1)/(2(k-1))), independent of P_d below r_crit
    for p_u, p_d in ((7.013e5, 1.013e5), (7.013e5, 3.0e5), (4.0e5, 1.013e5)):
        book = AREA * p_u * math.sqrt(K / (R * T)) * (2.0 / (K + 1.0)) ** ((K + 1.0) / (2.0 * (K - 1.0)))
        assert flow(AREA, p_u, p_d, params) == pytest.approx(book, rel=1e-12)
    # the number itself: ~3.3 g/s through 2 mm^2 from 7 bar abs
    assert flow(AREA, 7.013e5, 1.013e5, params) == pytest.approx(3.31e-3, rel=0.01)


@pytest.mark.parametrize("flow", both(gas.orifice_flow))
def test_orifice_flow_subsonic_matches_textbook(flow, params):
    # m = c_f A P_u sqrt(2k/((k-1) R T)) sqrt(r^(2/k) - r^((k+1)/k)); the fast Psi is within
    # 2e-8 C1 of the definition, i.e. < 1e-6 relative down to r = 0.99 where Psi ~ 0.008
    p_u = 7.013e5
    for r in (0.6, 0.8, 0.95, 0.99):
        book = AREA * p_u * math.sqrt(2.0 * K / ((K - 1.0) * R * T)) * math.sqrt(
            r ** (2.0 / K) - r ** ((K + 1.0) / K))
        assert flow(AREA, p_u, r * p_u, params) == pytest.approx(book, rel=1e-6)


@pytest.mark.parametrize("flow", both(gas.orifice_flow))
def test_orifice_flow_antisymmetric_and_zero_at_equal_pressure(flow, params):
    rng = np.random.default_rng(0)
    for _ in range(200):
        a, b = rng.uniform(0.5e5, 8e5, size=2)
        f = flow(AREA, a, b, params)
        # the same expression with the sign flipped; the compiled code is built with fastmath
        # (reassociation, FMA contraction) and may round the two branches differently by an ulp
        assert flow(AREA, b, a, params) == pytest.approx(-f, rel=1e-14)
        assert (f > 0) == (a > b)  # from the higher pressure to the lower
    for p in (1.013e5, 4e5, 7.013e5):
        assert flow(AREA, p, p, params) == 0.0
    assert flow(0.0, 7e5, 1e5, params) == 0.0  # closed path
    assert flow(-1e-9, 7e5, 1e5, params) == 0.0  # a closed land never gives negative area
    # proportional to the area
    assert flow(2 * AREA, 7e5, 3e5, params) == pytest.approx(2 * flow(AREA, 7e5, 3e5, params), rel=1e-14)


def test_chamber_flows_directions(params):
    P = params
    # a chamber between atmosphere and supply: the supply path fills, the exhaust path vents
    m_in, m_out = gas.chamber_flows(AREA, AREA, 3e5, P)
    assert m_in == pytest.approx(gas.orifice_flow.py_func(AREA, P.P_sup, 3e5, P), rel=1e-14)
    assert m_out == pytest.approx(gas.orifice_flow.py_func(AREA, 3e5, P.P_atm, P), rel=1e-14)
    assert m_in > 0 and m_out > 0
    # above supply the supply path carries gas back out; below atmosphere the exhaust path sucks in
    m_in, m_out = gas.chamber_flows(AREA, 0.0, 1.1 * P.P_sup, P)
    assert m_in == 0.0 and m_out > 0
    m_in, m_out = gas.chamber_flows(0.0, AREA, 0.9 * P.P_atm, P)
    assert m_in > 0 and m_out == 0.0
    # at the source pressures nothing flows
    assert gas.chamber_flows(AREA, 0.0, P.P_sup, P) == (0.0, 0.0)
    assert gas.chamber_flows(0.0, AREA, P.P_atm, P) == (0.0, 0.0)


def test_pressure_rate_physics(make_params):
    # isothermal (all alphas 1) rigid chamber: p V = m R T, so dp/dt = R T (dm/dt) / V
    P = make_params(gas={"alpha": 1.0, "alpha_in": 1.0, "alpha_out": 1.0})
    V = 3e-6
    assert gas.pressure_rate(3e5, V, 0.0, 2e-3, 0.5e-3, P) == pytest.approx(R * T * 1.5e-3 / V, rel=1e-12)
    # closed chamber (no flow) being compressed: polytropic, d ln p / d ln V = -alpha
    P = make_params(gas={"alpha": 1.2})
    p, dV = 3e5, -1e-6
    assert gas.pressure_rate(p, V, dV, 0.0, 0.0, P) / p == pytest.approx(-1.2 * dV / V, rel=1e-12)


# --- the valve against its datasheet ----------------------------------------------------------

ANR_PRESSURE = 1.0e5  # ISO 8778 standard reference atmosphere: 100 kPa, 20 C
ANR_TEMPERATURE = 293.15


def test_nominal_flow_of_the_shipped_valve_is_the_datasheets(repo_root):
    """MPYE-5-M5: 100 l/min (ANR) at 6 bar supply with a 1 bar drop across the open valve.

    The flow is computed through the model as the plant computes it: the fully open spool's
    supply path into a chamber held at 6 bar gauge - 1 bar, from the shipped config."""
    from hal.configfile import load_tree, validate
    from hal.model.params import ModelParams, PlantConfig
    from hal.model.valve import cylinder_areas

    P = ModelParams.from_config(validate(PlantConfig, load_tree(repo_root / "config" / "joint.yaml"), "plant"))
    assert P.P_sup == pytest.approx(6.0e5 + 1.013e5)  # 6 bar gauge
    _, _, rod_supply, _ = cylinder_areas.py_func(1.0, P)  # x = +1 opens supply -> rod side fully
    m_in, m_out = gas.chamber_flows.py_func(rod_supply, 0.0, P.P_sup - 1.0e5, P)
    assert m_out == 0.0
    rho_anr = ANR_PRESSURE / (R * ANR_TEMPERATURE)
    litres_per_minute = m_in / rho_anr * 1e3 * 60.0
    assert litres_per_minute == pytest.approx(100.0, rel=0.01)
