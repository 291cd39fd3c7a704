"""The SIL plant's public API and the `sil` driver: construction, state, sensors,
determinism, divergence, lifecycle."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest

import hal
import hal.contract
import hal.sil.sensors
from hal.contract import ALL_VALID, CycleInfo, LifecycleError, LifecycleState, SensorStatus, ValveCommand
from hal.model.dynamics import new_scratch, rk4
from hal.model.flat import flatten, unflatten
from hal.sil import Plant, PlantDivergedError
from hal.sil.driver import SilDriver
from pneuctl.config import load_config
from tests.conftest import bits


def pressures(plant):
    s = plant.state
    return [s.p11, s.p12, s.p21, s.p22]


# --- construction and state ----------------------------------------------------------------


def test_from_config_file(repo_root):
    plant = Plant.from_config(repo_root / "config" / "sil.yaml")
    assert plant.h == 1e-5 and plant.sil.seed == 1
    assert plant.params.r == 0.018 and plant.params.P_sup == 7.013e5  # from joint.yaml via extends
    assert plant.contact is None  # contact.enabled: false
    plant.advance(5.0, 5.0, 0.01)
    assert plant.t == pytest.approx(0.01, abs=1e-12)


def test_state_in_si_units(make_plant):
    plant = make_plant()
    P = plant.params
    s = plant.state
    assert (s.q, s.dq, s.xs1, s.xs2) == (0.0, 0.0, 0.0, 0.0)
    # absolute pascals (not bar, not gauge): bore sides at the configured 2e5 Pa, rod sides
    # such that both tendons carry 15 N -+ half the gravity load, between atmosphere and supply
    assert s.p11 == s.p21 == 2.0e5
    for p in (s.p12, s.p22):
        assert P.P_atm < p < P.P_sup
    F1, F2 = plant.tensions()
    assert F1 + F2 == pytest.approx(30.0, rel=1e-12)
    assert 0.018 * (F1 - F2) == pytest.approx(0.10 * 9.80665 * 0.05, rel=1e-12)
    # volumes at q = 0: dead volume plus half the stroke of each piston area, m^3 (a few cm^3)
    A1 = math.pi * 0.010 ** 2 / 4
    A2 = A1 - math.pi * 0.004 ** 2 / 4
    V = [1.3e-6 + A1 * 0.025, 1.3e-6 + A2 * 0.025] * 2
    assert plant.volumes() == pytest.approx(V, rel=1e-12)
    # masses: ideal gas m = p V / (R T), kg: a few cm^3 of air at 2-4.5 bar is ~10 mg
    m = [p * v / (287.0 * 293.0) for p, v in zip(pressures(plant), V)]
    assert s.masses == pytest.approx(m, rel=1e-12)
    assert all(5e-6 < x < 3e-5 for x in s.masses)
    assert set(s.as_dict()) >= {"q", "dq", "p11", "p12", "p21", "p22", "xs1", "xs2", "m11", "m22"}


def test_set_state_resets_masses_and_keeps_the_rest(make_plant):
    plant = make_plant()
    before = plant.state.as_dict()
    plant.set_state(q=0.1, p12=5.0e5)
    s = plant.state
    assert s.q == 0.1 and s.p12 == 5.0e5
    assert s.p11 == before["p11"] and s.p22 == before["p22"] and s.dq == before["dq"]
    V = plant.volumes()
    assert s.masses == pytest.approx([p * v / (287.0 * 293.0) for p, v in zip(pressures(plant), V)], rel=1e-12)


def test_voltages_of_any_numeric_type_run_the_warmed_up_code(make_plant):
    # the warm-up compiles rk4 for float voltages; an int (10, 0, ...) must not trigger a second
    # numba compilation (seconds) inside a running loop, and must give the same result as the float
    a, b = make_plant(), make_plant()
    before = set(rk4.signatures)
    a.advance(10, 0, 1e-3)
    a.advance(np.float32(7.5), 5, 1e-3)
    assert set(rk4.signatures) == before
    b.advance(10.0, 0.0, 1e-3)
    b.advance(7.5, 5.0, 1e-3)
    assert a.state.as_dict() == b.state.as_dict()


def test_advance_time_bookkeeping(make_plant):
    plant = make_plant()
    for _ in range(10):
        plant.advance(5.0, 5.0, 4e-4)  # one control cycle = 40 steps
    assert plant.t == pytest.approx(4e-3, rel=1e-12)
    plant.advance(5.0, 5.0, 2.5e-5)  # not a whole number of steps: two steps and a half step
    assert plant.t == pytest.approx(4.025e-3, rel=1e-12)
    plant.advance(5.0, 5.0, 0.0)
    assert plant.t == pytest.approx(4.025e-3, rel=1e-12)
    with pytest.raises(ValueError):
        plant.advance(5.0, 5.0, -1e-3)


def test_flat_params_rebuild_the_same_model_params_in_compiled_code(make_params):
    # unflatten lists the fields by position: a field added to ModelParams, or two swapped,
    # must fail here rather than integrate the wrong physics
    import numba

    P = make_params(link={"inertia": 2.5e-4}, gas={"temperature": 300.0})
    back = numba.njit(lambda pv: unflatten(pv))(flatten(P))
    assert type(back) is type(P) and back == P
    with pytest.raises(ValueError, match="psi_poly"):
        flatten(P._replace(psi_poly=(1.0, 2.0)))


def _counting_rk4(monkeypatch, *plants):
    """The compiled calls of these plants (their entry points: rk4's, and the driver's read,
    which takes rk4's arguments first)."""
    calls = []

    def counted(fn):
        def call(*a):
            calls.append(a[5:8])  # (h, n, h_rest)
            return fn(*a)
        return call

    for p in plants:
        monkeypatch.setattr(p, "_rk4", counted(p._rk4))
        monkeypatch.setattr(p, "_read", counted(p._read))
    return calls


def test_a_shorter_last_step_is_folded_into_the_one_call_and_integrates_as_its_own_step(make_plant, monkeypatch):
    """A duration that is no whole number of steps: n steps of h and one of the rest, in one
    compiled call, bit-identical to integrating the two parts separately."""
    a, b = make_plant(contact={"enabled": True, "angle": -0.01}), make_plant(contact={"enabled": True, "angle": -0.01})
    h = a.h
    calls = _counting_rk4(monkeypatch, a, b)
    for k in range(30):
        a.advance(4.0 + 0.1 * k, 6.5 - 0.05 * k, 4.3e-4 / 3.0)  # 14 steps and a third of a step
    assert len(calls) == 30
    n = int(4.3e-4 / 3.0 / h + 1e-9)
    rest = 4.3e-4 / 3.0 - n * h
    assert n == 14 and 0.3 * h < rest < 0.4 * h
    pv, scratch, t = flatten(b.params), new_scratch(), 0.0
    for k in range(30):
        u1, u2 = 4.0 + 0.1 * k, 6.5 - 0.05 * k
        assert rk4(b.x, u1, u2, b.env, pv, h, n, 0.0, scratch) == (n, -1)
        assert rk4(b.x, u1, u2, b.env, pv, rest, 1, 0.0, scratch) == (1, -1)
        t += n * h
        t += rest
    assert a.x.tobytes() == b.x.tobytes()
    assert a.t == t


def test_the_real_time_driver_across_missed_cycles_equals_lockstep_to_the_bit(make_plant, monkeypatch):
    """After an overrun the sil driver advances through the missed periods in one call (one
    compiled call per read); the plant ends exactly where period-by-period stepping ends."""
    period = 4e-4
    rt, ls = SilDriver(make_plant(), period), SilDriver(make_plant(), period)
    for d in (rt, ls):
        d.configure()
        d.activate()
    calls = _counting_rk4(monkeypatch, rt.plant)
    rt_index = (0, 1, 4, 5, 9, 10)  # cycles 2-3 and 6-8 missed
    for i in rt_index:
        rt.read(CycleInfo(index=i))
        rt.write(ValveCommand(5.0 + 0.3 * i, 5.0 - 0.2 * i), CycleInfo(index=i))
    assert [c[1] for c in calls] == [40, 120, 40, 160, 40]
    u = (5.0, 5.0)
    for i in range(11):
        ls.read(CycleInfo(index=i, lockstep=True))
        if i in rt_index:
            u = (5.0 + 0.3 * i, 5.0 - 0.2 * i)
        ls.write(ValveCommand(*u), CycleInfo(index=i, lockstep=True))
    assert rt.plant.x.tobytes() == ls.plant.x.tobytes()
    assert rt.plant.t == pytest.approx(ls.plant.t, rel=1e-15)


# --- sensors -------------------------------------------------------------------------------


def test_sensors_consistent_with_state(make_plant):
    plant = make_plant(initial={"q": 0.2})
    plant.advance(7.0, 4.0, 0.02)  # somewhere off the initial state, moving
    P = plant.params
    lsb = 1.0e6 / (2 ** 16 - 1)  # 0..10 bar abs over 16 bits: 15.3 Pa
    seq0 = plant.sensors().index
    for i in range(50):
        plant.advance(7.0, 4.0, 4e-4)
        s = plant.sensors()
        assert s.index == seq0 + i + 1 and s.t_ns == round(plant.t * 1e9) and s.status == SensorStatus.OK
        assert s.valid == ALL_VALID
        # 1000 Pa noise std: 6 sigma plus one quantisation step bounds every one of 200 samples
        # (P(|z| > 6) ~ 2e-9 each)
        for meas, true in zip((s.p11, s.p12, s.p21, s.p22), pressures(plant)):
            assert abs(meas - true) < 6 * 1000.0 + lsb
            assert (meas / lsb) == pytest.approx(round(meas / lsb), abs=1e-6)  # on the ADC grid
        # encoders: no noise by default, quantised to 1 um: x_p1 = -r q, x_p2 = r q within half a count
        assert abs(s.x1 - (-P.r * plant.state.q)) <= 0.5e-6 + 1e-15
        assert abs(s.x2 - P.r * plant.state.q) <= 0.5e-6 + 1e-15
        assert (s.x2 - s.x1) / (2 * P.r) == pytest.approx(plant.state.q, abs=0.5e-6 / P.r + 1e-12)


def test_sensor_range_clips(make_plant):
    # a sensor rated to 5 bar abs reads its full scale when the chamber is at 7 bar
    plant = make_plant(sensors={"pressure_max": 5.0e5, "pressure_noise": 0.0})
    plant.lock()
    plant.advance(10.0, 10.0, 0.05)
    s = plant.sensors()
    assert plant.state.p12 > 6.9e5
    assert s.p12 == pytest.approx(5.0e5, abs=1e-6)


def test_the_drivers_one_call_read_equals_advance_then_measure(make_plant):
    """Plant.advance_and_measure (the sil driver's read: rk4 and the sensor model in one
    compiled call) gives the samples, state and time of advance + measure, to the bit: with
    clipping, encoder noise and past the end of a noise block."""
    cfg = {"sensors": {"pressure_max": 6.0e5, "encoder_noise": 2.0e-6, "pressure_noise": 3000.0}}
    a, b = make_plant(**cfg), make_plant(**cfg)
    sa, sb = hal.contract.SensorSample(), hal.contract.SensorSample()
    clipped = 0
    for k in range(hal.sil.sensors.BLOCK + 100):
        t = k * 4e-4
        u1, u2 = 5.0 + 3.0 * math.sin(2 * math.pi * 7 * t), 5.0 - 2.0 * math.sin(2 * math.pi * 11 * t)
        a.advance(u1, u2, 4e-4)
        a.measure(sa)
        b.advance_and_measure(u1, u2, 4e-4, sb)
        assert sa.as_tuple() == sb.as_tuple(), k
        clipped += sa.p12 == 6.0e5 or sa.p22 == 6.0e5
    assert a.x.tobytes() == b.x.tobytes() and a.t == b.t
    assert clipped > 0
    with pytest.raises(PlantDivergedError, match="valve voltage u2 is nan"):
        b.advance_and_measure(5.0, math.nan, 4e-4, sb)


def test_sensor_quantisation_compiled_rounds_as_python():
    """sensors.transduce inlined in compiled code (no fastmath) equals its Python form, exact
    ties (round half to even), clipping and negative positions included."""
    import numba

    from hal.sil.sensors import transduce

    f = numba.njit(error_model="numpy")(lambda p, x, n, c: transduce(p[0], p[1], p[2], p[3], x[0], x[1], n, c))
    rng = np.random.default_rng(5)
    consts = [(0.0, 1.0e6, 1.0e6 / (2 ** 16 - 1), 1.0e-6), (1.0e4, 4.0e5, 2.0, 0.25)]
    for c in consts:
        ca = np.array(c)
        for _ in range(3000):
            p = rng.uniform(-1e5, 1.2e6, 4)
            x = rng.uniform(-0.03, 0.03, 2)
            if c[2] == 2.0:  # exact halves of a step: 1e4 + 2 k + 1, and positions (2 k + 1) / 8
                p = 1.0e4 + 2.0 * rng.integers(-10, 2e5, 4) + 1.0
                x = (2.0 * rng.integers(-1000, 1000, 2) + 1.0) / 8.0
            n = rng.normal(0.0, 1.0, 6) * (c[2] != 2.0)
            want = transduce(*p.tolist(), *x.tolist(), n.tolist(), list(c))
            assert f(p, x, n, ca) == want


def test_fault_injection_skips_no_active_event(make_plant):
    """The injector's quiet path (no event can act) changes nothing: the same samples, errors
    and stalls as checking every event at every sample."""
    from hal.sil.faults import FaultEvent, FaultInjector

    rng = np.random.default_rng(11)
    kinds = ["drop", "freeze", "spike", "nan", "stale", "timeout", "transient_error", "stall"]
    for trial in range(20):
        events = []
        for _ in range(int(rng.integers(1, 5))):
            kind = str(rng.choice(kinds))
            d = {"at": float(rng.integers(0, 50)) * 4e-4, "kind": kind}
            if kind in ("drop", "freeze", "spike", "nan"):
                d["channel"] = str(rng.choice(["p11", "p22", "x1"]))
                d["value"] = 100.0
            d["duration"] = float(rng.choice([0.0, 4e-4, 4e-3])) if kind != "stall" else 4e-4
            if kind != "stall" and rng.random() < 0.2:
                d.pop("duration")
            events.append(FaultEvent.model_validate(d))
        fast, slow = FaultInjector(events), FaultInjector(events)
        slow._start, slow._end, slow._keep_prev = -math.inf, math.inf, True
        for f in (fast, slow):
            f.simulate_stalls = True
        plant = make_plant()
        for k in range(80):
            s = plant.sensors()
            a, b = s.copy(), s.copy()
            ea = eb = None
            try:
                fast.apply(a, k * 4e-4)
            except Exception as e:  # noqa: BLE001
                ea = repr(e)
            try:
                slow.apply(b, k * 4e-4)
            except Exception as e:  # noqa: BLE001
                eb = repr(e)
            assert (ea, bits(a.as_tuple()), fast.pending_stall) == (eb, bits(b.as_tuple()), slow.pending_stall), \
                (trial, k)


def test_truth_compiled_equals_the_equations_in_python(make_plant):
    """Plant.truth (one compiled call, no fastmath) gives what the model's equations give in
    Python, to the bit: free, in contact (penetrating and leaving), against an end stop, with
    an applied torque."""
    from hal.model import cylinder, joint

    plant = make_plant(contact={"enabled": True, "angle": -0.01})
    P = plant.params
    rng = np.random.default_rng(3)
    for k in range(2000):
        q = float(rng.uniform(-1.1 * P.q_stop, 1.1 * P.q_stop)) if k % 2 else float(rng.uniform(-0.02, 0.0))
        plant.set_state(q=q, dq=float(rng.normal(0.0, 2.0)), p11=float(rng.uniform(1e5, 7e5)),
                        p12=float(rng.uniform(1e5, 7e5)), p21=float(rng.uniform(1e5, 7e5)))
        plant.set_external_torque(float(rng.normal(0.0, 0.1)) if k % 3 else 0.0)
        if k % 5 == 0:
            plant.remove_contact()
        elif k % 5 == 1:
            plant.set_contact(-0.01)
        x, env = plant.x.tolist(), plant.env.tolist()
        F1 = cylinder.tension.py_func(x[2], x[3], P)
        F2 = cylinder.tension.py_func(x[4], x[5], P)
        tau_env = env[4] + joint.end_stop_torque.py_func(x[0], x[1], P)
        tau_c, touching = 0.0, False
        if env[0] != 0.0:
            c = joint.contact_torque.py_func(x[0], x[1], env[1], env[2], env[3])
            tau_env += c
            if x[0] < env[1]:
                tau_c, touching = c, True
        g = plant.truth()
        assert bits(dataclasses.astuple(g)) == bits((plant.t, x[0], x[1], F1, F2, P.r * (F1 - F2), tau_c, tau_env,
                                                      touching, F1 < 0.0 or F2 < 0.0)), k
        assert type(g.contact) is bool and type(g.slack) is bool


# --- determinism -----------------------------------------------------------------------------


def drive(plant, cycles=400):
    """Open-loop voltages that make everything move; one sample per 0.4 ms cycle."""
    out = []
    for k in range(cycles):
        t = k * 4e-4
        plant.advance(5.0 + 3.0 * math.sin(2 * math.pi * 7 * t), 5.0 - 2.0 * math.sin(2 * math.pi * 11 * t), 4e-4)
        out.append(plant.sensors().as_tuple())
    return out


def test_same_seed_same_samples(make_plant):
    a, b = make_plant(seed=7), make_plant(seed=7)
    sa, sb = drive(a), drive(b)
    assert sa == sb  # bit for bit
    assert a.x.tolist() == b.x.tolist()
    assert abs(a.state.q) > 1e-3  # the link moved: the comparison is not between two idle plants


def test_other_seed_changes_only_the_noise(make_plant):
    a, b = make_plant(seed=1), make_plant(seed=2)
    sa, sb = np.array(drive(a)), np.array(drive(b))
    # the true state does not depend on the sensor noise at all (open loop)
    assert a.x.tolist() == b.x.tolist()
    # columns: index, t_ns, host_ns, lost, p11, p12, p21, p22, x1, x2, valid, status
    quiet = [0, 1, 2, 3, 8, 9, 10, 11]
    assert np.array_equal(sa[:, quiet], sb[:, quiet])  # encoders have no noise
    d = (sa[:, 4:8] - sb[:, 4:8]).ravel()
    assert np.count_nonzero(d) > 0.99 * d.size
    # difference of two independent N(0, 1000 Pa) draws: std 1000 sqrt(2) Pa; 1600 samples
    # estimate it to ~1.8 % (1 sigma), so +-10 % is 5.6 sigma. Quantisation adds 15 Pa/sqrt(6)
    std = d.std()
    print(f"std of pressure sample differences {std:.0f} Pa (expected {1000 * math.sqrt(2):.0f})")
    assert std == pytest.approx(1000.0 * math.sqrt(2), rel=0.1)
    assert abs(d.mean()) < 5 * std / math.sqrt(d.size)


# --- divergence ------------------------------------------------------------------------------


def time_in(message):
    m = re.search(r"t = ([0-9.eE+-]+) s", message)
    assert m, f"no simulated time in {message!r}"
    return float(m.group(1))


@pytest.mark.parametrize("u1, u2, name", [(math.nan, 5.0, "u1"), (5.0, math.nan, "u2"), (math.inf, 5.0, "u1")])
def test_bad_voltage_raises(make_plant, u1, u2, name):
    plant = make_plant()
    plant.advance(5.0, 5.0, 1e-3)
    before, t0 = plant.x.copy(), plant.t
    with pytest.raises(PlantDivergedError) as ei:
        plant.advance(u1, u2, 1e-3)
    msg = str(ei.value)
    assert name in msg and time_in(msg) == pytest.approx(t0, abs=1e-6)
    # nothing was integrated with it
    assert plant.t == t0 and plant.x.tolist() == before.tolist()
    assert isinstance(ei.value, hal.DriverError)  # the loop treats it as a driver fault


@pytest.mark.parametrize("state, name", [
    ({"p11": -1.0e4}, "p11"),  # the first step leaves it negative
    ({"p22": -1.0}, "p22"),  # the first step would carry it back above zero: still an error
    ({"p12": 1.0e8}, "p12"),  # ~140 times supply
    ({"dq": math.nan}, "dq"),
    ({"q": 3.0}, "q"),  # beyond the stroke (|q| <= 1.39 rad)
])
def test_non_physical_state_raises_and_latches(make_plant, state, name):
    plant = make_plant()
    plant.advance(5.0, 5.0, 2e-3)
    plant.set_state(**state)
    with pytest.raises(PlantDivergedError) as ei:
        plant.advance(5.0, 5.0, 1e-3)
    msg = str(ei.value)
    assert re.search(rf"\b{name}\b", msg), msg
    assert time_in(msg) == pytest.approx(plant.t, abs=1e-6)
    assert 2e-3 - 1e-9 <= plant.t <= 2e-3 + 1e-5  # stopped at (or one step after) the bad state
    t_stop = plant.t
    # latched: no silent continuation on the next call either
    with pytest.raises(PlantDivergedError):
        plant.advance(5.0, 5.0, 1e-3)
    assert plant.t == t_stop
    # a physical state set again clears it
    plant.set_state(q=0.0, dq=0.0, p11=2e5, p12=4e5, p21=2e5, p22=4e5)
    plant.advance(5.0, 5.0, 1e-3)
    assert plant.t == pytest.approx(t_stop + 1e-3, rel=1e-9)


def test_huge_velocity_diverges_with_time_in_message(make_plant):
    # 1e6 rad/s carries the pistons far past the stroke ends in the first 10 us step
    plant = make_plant()
    plant.set_state(dq=1e6)
    with pytest.raises(PlantDivergedError) as ei:
        plant.advance(5.0, 5.0, 1e-3)
    msg = str(ei.value)
    assert re.search(r"\b(q|p1[12]|p2[12])\b", msg) and time_in(msg) == pytest.approx(1e-5, abs=1e-6)


# --- the sil driver --------------------------------------------------------------------------


@pytest.fixture
def driver(repo_root):
    cfg = load_config(repo_root / "config" / "sil.yaml")
    d = hal.create_driver("sil", cfg)
    yield d
    d.close()


def test_driver_lifecycle(driver):
    assert "sil" in hal.available_drivers()
    assert driver.lifecycle is LifecycleState.UNCONFIGURED
    with pytest.raises(LifecycleError):
        driver.activate()  # not configured
    safe = ValveCommand(4.5, 5.5)
    driver.configure(safe_command=safe)
    assert driver.lifecycle is LifecycleState.INACTIVE
    with pytest.raises(LifecycleError):
        driver.configure()
    # read()/write() are the hot path and unchecked by contract (hal/contract.py), so a write
    # before activate is accepted -- but activate() must then override it with the safe command
    driver.write(ValveCommand(10.0, 0.0), CycleInfo())
    driver.activate()
    assert driver.lifecycle is LifecycleState.ACTIVE
    assert driver.command == safe

    # the first read is the initial state, at t = 0; the plant then advances to each read's
    # cycle index times the loop period
    s = driver.read(CycleInfo(index=0))
    assert (s.index, s.t_ns, s.lost) == (1, 0, 0)
    assert (s.p11, s.p21) == (pytest.approx(2e5, abs=5e3), pytest.approx(2e5, abs=5e3))
    driver.write(ValveCommand(10.0, 0.0), CycleInfo(index=0))  # pull tendon 1, release tendon 2
    F1_0 = driver.truth().F_t1
    for k in range(1, 26):
        s = driver.read(CycleInfo(index=k, start_ns=k * 400_000))
    assert s.index == 26 and s.t_ns == 25 * 400_000 and s.host_ns == 25 * 400_000
    tr = driver.truth()
    assert tr.t * 1e9 == pytest.approx(s.t_ns, abs=1e-3)
    assert tr.F_t1 > F1_0 + 5.0 and tr.F_t2 < 10.0 and tr.tau_m > 0.1  # the write took effect
    assert tr.dq > 0
    assert s is driver.read(CycleInfo(index=25))  # the driver's own sample object, updated in place

    # two missed cycles (an overrun): the valves held for three periods, two samples lost
    s = driver.read(CycleInfo(index=28, missed=2))
    assert s.t_ns == 28 * 400_000 and s.lost == 2
    assert driver.diagnostics() == {"lost_samples": 2}

    driver.close()
    assert driver.lifecycle is LifecycleState.CLOSED
    assert driver.command == safe  # closing commands the safe state
    driver.close()  # idempotent
    with pytest.raises(LifecycleError):
        driver.activate()


def test_driver_truth_is_plain_data(driver):
    # telemetry serialises GroundTruth: it must hold plain Python numbers and bools
    driver.configure()
    driver.activate()
    driver.read(CycleInfo(index=0))
    driver.read(CycleInfo(index=1))
    tr = driver.truth()
    assert type(tr.slack) is bool and type(tr.contact) is bool
    row = json.loads(json.dumps(dataclasses.asdict(tr)))
    assert row["t"] == pytest.approx(4e-4)


def test_driver_is_deterministic(repo_root):
    def run():
        d = hal.create_driver("sil", load_config(repo_root / "config" / "sil.yaml"))
        d.configure()
        d.activate()
        out = []
        for k in range(100):
            out.append(d.read(CycleInfo(index=k)).as_tuple())
            d.write(ValveCommand(5.0 + 0.03 * k, 5.0 - 0.02 * k), CycleInfo(index=k))
        d.close()
        return out

    assert run() == run()


@pytest.mark.parametrize("channel", ["p12", "x1"])
@pytest.mark.parametrize("duration,n_bad", [(0.0, 1), (0.002, 5)], ids=["one-sample", "2ms"])
def test_nan_fault_reads_nan_in_that_channel_for_that_time_only(make_plant, channel, duration, n_bad):
    """`nan`: the channel reads NaN from `at` for `duration`, with a clean status (only the value
    can tell), and every other channel, sample and the plant itself are those of a clean run."""
    at = 0.01  # sample 25 (t = 25 Ts)
    faulty = SilDriver(make_plant(faults=[{"at": at, "kind": "nan", "channel": channel, "duration": duration}]), 4e-4)
    clean = SilDriver(make_plant(), 4e-4)
    for d in (faulty, clean):
        d.configure()
        d.activate()
    fields = [f.name for f in dataclasses.fields(faulty.read(CycleInfo(index=0)))]
    clean.read(CycleInfo(index=0))
    bad = []
    for k in range(1, 60):
        cmd = ValveCommand(5.0 + 0.02 * k, 5.0 - 0.01 * k)
        faulty.write(cmd, CycleInfo(index=k - 1))
        clean.write(cmd, CycleInfo(index=k - 1))
        a, b = faulty.read(CycleInfo(index=k)), clean.read(CycleInfo(index=k))
        for f in fields:
            va, vb = getattr(a, f), getattr(b, f)
            if f == channel and isinstance(va, float) and math.isnan(va):
                bad.append(k)
            else:
                assert va == vb, (k, f)
        assert faulty.truth() == clean.truth()
    assert bad == list(range(25, 25 + n_bad))
    faulty.close()
    clean.close()
