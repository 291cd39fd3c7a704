""""ok" means it runs: every config that `check-config` accepts can start.

The reproduced cases (each passed `check-config`, then `sim` crashed or ran on nonsense), and a
property test: configs with values sampled across every physical field's accepted range
(its bounds and random points, fixed seed) are either refused with one-line errors, or build
the SIL plant and the control chain and run 200 lockstep cycles without an exception.
"""

from __future__ import annotations

import math
import random
import re
import textwrap
import typing
from pathlib import Path

import annotated_types as at
import pytest
import yaml
from click.testing import CliRunner
from pydantic import BaseModel

import hal
from hal.configfile import ConfigError
from hal.contract import CycleInfo
from hal.model.params import ModelParams, PlantConfig, Plausible
from hal.model.stability import RK4_LIMIT, modes
from hal.sil.config import SilConfig
from pneuctl.cli import main
from pneuctl.config import Config, load_config
from pneuctl.control.cycle import ControlCycle, safe_command_of

ROOT = Path(__file__).resolve().parents[1]
SIL = ROOT / "config" / "sil.yaml"


@pytest.fixture
def in_tmp(tmp_path, monkeypatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def write(directory: Path, name: str, text: str) -> Path:
    p = directory / name
    p.write_text(textwrap.dedent(text).lstrip("\n"))
    return p


def check(*args: str):
    return CliRunner().invoke(main, ["check-config", *args])


def errors(result) -> list[str]:
    assert isinstance(result.exception, SystemExit), result.exc_info
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.stderr and result.stdout == ""
    return result.stderr.splitlines()


def run_cycles(cfg: Config, n: int = 200) -> None:
    """Build the SIL plant and the control chain as `pneuctl sim` does; run n lockstep cycles."""
    cycle = ControlCycle.from_config(cfg)
    driver = hal.create_driver("sil", cfg)
    driver.configure(safe_command_of(cfg.plant))
    driver.activate()
    period_ns = round(cfg.loop.period * 1e9)
    try:
        for k in range(n):
            info = CycleInfo(index=k, deadline_ns=k * period_ns, start_ns=k * period_ns, period_ns=period_ns)
            s = driver.read(info)
            cmd = cycle.step(s, k)
            assert math.isfinite(cmd.u1) and math.isfinite(cmd.u2), (k, cmd)
            driver.write(cmd, info)
    finally:
        driver.close()


def over_sil(directory: Path, body: str) -> Path:
    return write(directory, "x.yaml", f"extends: {SIL}\n" + textwrap.dedent(body).lstrip("\n"))


# --- the reproduced cases: check-config said ok, then sim crashed ------------------------


REPRODUCED = {
    "negative-initial-pressure": (
        "sil: {initial: {pressures: [-1.0e+5, 2.0e+5, 2.0e+5, 2.0e+5]}}\n",
        ["x.yaml: sil.initial.pressures.0: p11 = -1e+05 Pa must lie in [watchdog.pressure_min = 50000, "
         "p_supply = 701300] Pa"]),
    "initial-pretension-above-the-tension-range": (
        "sil: {initial: {pretension: 100.0}}\n",
        ["x.yaml: sil.initial.pretension: the initial tensions, pretension +- gravity / (2 r) = 101.4 and 98.64 N, "
         "must lie within [F_min, F_max] = [5, 34] N (got pretension 100)",
         "x.yaml: sil.initial.pretension: gives the initial chamber pressures p12 = 1.755e+06, p22 = 1.714e+06 Pa; "
         "each must lie in [watchdog.pressure_min = 50000, p_supply = 701300] Pa (rod sides are set to make the "
         "tensions from bore_pressure 200000 Pa)"]),
    "initial-pretension-below-the-tension-range": (
        "sil: {initial: {pretension: 2.0}}\n",
        ["x.yaml: sil.initial.pretension: the initial tensions, pretension +- gravity / (2 r) = 3.362 and 0.638 N, "
         "must lie within [F_min, F_max] = [5, 34] N (got pretension 2)"]),
    "allocation-pretension-outside-the-tension-range": (
        "controller: {allocation: {pretension: 40.0}}\n",
        ["x.yaml: controller.allocation.pretension: must lie inside (F_min, F_max) = (5, 34) N of the "
         "controller's model (got 40)"]),
    "bore-1e200": (  # an OverflowError inside check-config
        "plant: {cylinder: {bore: 1.0e+200}}\n",
        ["x.yaml: plant.cylinder.bore: must be <= 0.2 (got 1e+200); catalogue cylinders have 1 mm .. 200 mm"]),
    "p_supply-1e300": (  # and it lifted the watchdog's pressure limit to 1e300
        "plant: {gas: {p_supply: 1.0e+300}}\n",
        ["x.yaml: plant.gas.p_supply: must be <= 1200000 (got 1e+300); cylinders and proportional valves are "
         "rated to 10 bar gauge"]),
    "inertia-1e300": (
        "plant: {link: {inertia: 1.0e+300}}\n",
        ["x.yaml: plant.link.inertia: must be <= 10 (got 1e+300); 1e-7 (a bare 10 mm pulley) .. 10 kg m^2 "
         "(a 1 m arm of 10 kg)"]),
}


@pytest.mark.parametrize("case", list(REPRODUCED), ids=list(REPRODUCED))
def test_reproduced_case_is_refused_by_check_config(in_tmp, case):
    body, expected = REPRODUCED[case]
    over_sil(in_tmp, body)
    assert errors(check("x.yaml")) == expected


@pytest.mark.parametrize("case", list(REPRODUCED), ids=list(REPRODUCED))
def test_reproduced_case_is_refused_by_sim_before_it_runs(in_tmp, case):
    over_sil(in_tmp, REPRODUCED[case][0])
    write(in_tmp, "s.yaml", "name: s\nconfig: x.yaml\nduration: 0.05\n")
    r = CliRunner().invoke(main, ["sim", "s.yaml", "--out", "out"])
    assert errors(r) == REPRODUCED[case][1]
    assert not (in_tmp / "out").exists()


def test_every_bad_value_is_blamed_on_the_file_that_set_it(in_tmp):
    # an initial pressure problem caused by a supply lowered in the rig file, not by sil.yaml's bore pressure
    over_sil(in_tmp, "plant: {gas: {p_supply: 3.7e+5}, tendon: {force_max: 17.0}}\n")
    (line,) = errors(check("x.yaml"))
    assert line.startswith("x.yaml: plant.gas.p_supply: gives the initial chamber pressures p12 = ")


# --- further cross-field checks ---------------------------------------------------------


@pytest.mark.parametrize("body, expected", [
    ("sil: {initial: {q: 2.0}}\n",
     "x.yaml: sil.initial.q: must lie within the stroke, |q| <= L / (2 r) = 1.389 rad (got 2)"),
    ("sil: {initial: {bore_pressure: 3.0e+4}}\n",
     "x.yaml: sil.initial.bore_pressure: gives the initial chamber pressures p11 = 3e+04, p21 = 3e+04 Pa; each "
     "must lie in [watchdog.pressure_min = 50000, p_supply = 701300] Pa (rod sides are set to make the tensions "
     "from bore_pressure 30000 Pa)"),
    ("sil: {initial: {spool: [0.0, 1.5]}}\n", "x.yaml: sil.initial.spool.1: must be <= 1 (got 1.5)"),
    ("sil: {sensors: {pressure_max: 7.4e+5}}\n",  # above supply, below the watchdog's limit
     "x.yaml: sil.sensors.pressure_max: the watchdog's upper pressure limit p_supply + pressure_margin = 751300 "
     "Pa is above what the sensors read (740000 Pa): it could never trip"),
    ("sil: {contact: {angle_deg: -120.0}}\n",
     "x.yaml: sil.contact.angle_deg: the contact must lie within the stroke, |q_c| <= 1.389 rad (got -2.094 rad)"),
    ("watchdog: {pressure_min: 1.5e+5}\n",
     "x.yaml: watchdog.pressure_min: must be below the ambient p_atm = 101300 Pa, or a vented chamber is a fault "
     "(got 150000)"),
    ("plant: {end_stop: {stiffness: 5.0}}\n",
     "x.yaml: plant.end_stop.stiffness: the end stops cannot hold the cylinders: k_stop x margin / r = 5 x 0.002 "
     "/ 0.018 = 0.556 N m at the stroke end, below the largest torque of both cylinders and gravity, 1.61 N m; "
     "need k_stop >= 14.5 N m/rad"),
    ("controller: {model: {cylinder: {bore: 1.0e+200}}}\n",
     "x.yaml: controller.model.cylinder.bore: must be <= 0.2 (got 1e+200); catalogue cylinders have 1 mm .. 200 mm"),
], ids=["q-outside-stroke", "bore-pressure-below-watchdog", "spool", "sensor-below-supply", "contact-angle",
        "watchdog-min-above-atm", "end-stop-too-soft", "controller-model"])
def test_cross_field_check(in_tmp, body, expected):
    over_sil(in_tmp, body)
    assert errors(check("x.yaml")) == [expected]


def test_initial_velocity_the_end_stops_cannot_take_is_refused(in_tmp):
    # found by sampling: accepted, then the link left its stroke 67 ms into the run
    over_sil(in_tmp, "plant: {link: {inertia: 0.44}}\nsil: {initial: {dq: 26.6}}\n")
    assert errors(check("x.yaml")) == [
        "x.yaml: sil.initial.dq: the link starts with 0.5 J_c dq^2 = 156 J, more than the end stops take before "
        "the stroke end against the cylinders' largest torque: 0.5 k_stop (margin / r)^2 - 1.61 N m x margin / r "
        "= 1.06 J (got dq 26.6 rad/s, J_c 0.44 kg m2)"]
    over_sil(in_tmp, "plant: {link: {inertia: 0.44}}\nsil: {initial: {dq: 2.0}}\n")
    r = check("x.yaml")
    assert r.exit_code == 0, r.output
    run_cycles(load_config("x.yaml"), 2500)  # 1 s: into the end stop and back


def test_watchdog_limit_cannot_be_lifted_out_of_reach(in_tmp):
    over_sil(in_tmp, "watchdog: {pressure_margin: 1.0e+300}\n")
    assert errors(check("x.yaml")) == [
        "x.yaml: watchdog.pressure_margin: the watchdog's upper pressure limit p_supply + pressure_margin = 1e+300 "
        "Pa is above what the sensors read (1e+06 Pa): it could never trip",
        "x.yaml: watchdog.pressure_margin: must be at most p_supply = 701300 Pa: a limit above twice the supply "
        "is no plausibility check (got 1e+300)"]


# --- RK4 stability at the plant's step --------------------------------------------------


def test_shipped_plant_is_inside_the_stability_bound_with_margin():
    P = load_config(SIL).model
    worst = max(m.lam for m in modes(P, 50.0, 50.0)) * 1e-5
    assert 1.0 < worst < RK4_LIMIT  # the contact damping d_c / J_c dominates: 1.68


def test_sensors_must_read_up_to_supply(in_tmp):
    over_sil(in_tmp, "sil: {sensors: {pressure_max: 6.0e+5}}\n")
    assert errors(check("x.yaml"))[0] == (
        "x.yaml: sil.sensors.pressure_max: the pressure sensors read up to 600000 Pa, below the supply p_supply = "
        "701300 Pa: a chamber near supply would be seen wrong")


def test_unstable_step_is_refused_with_the_arithmetic(in_tmp):
    over_sil(in_tmp, "sil: {step: 5.0e-5, contact: {enabled: true}}\n")
    (line,) = errors(check("x.yaml"))
    assert line == (
        "x.yaml: sil.step: the plant is not stable at its RK4 step: the joint on its end stop and contact has "
        "|lambda| <= (d + sqrt(d^2 - 4 J_c k)) / (2 J_c) with d = d_stop + d_c = 2 + 50 N m s/rad, k = 254.5 "
        "N m/rad, J_c = 0.0003097 kg m2 = 1.68e+05 1/s, and |lambda h| = 1.68e+05 x 5e-05 s = 8.39 > 2.5 (RK4 is "
        "stable up to 2.6 .. 2.8); use sil.step <= 1.5e-05 s or a softer or less damped contact and end stop, or "
        "more inertia")


@pytest.mark.parametrize("body, field", [
    ("plant: {valve: {spool_frequency: 2000.0, spool_damping: 10.0}}\nsil: {step: 1.0e-4}\n",
     "plant.valve.spool_frequency"),
    ("plant: {cylinder: {dead_volume: 1.0e-8}}\n", "plant.cylinder.dead_volume"),
    ("plant: {link: {inertia: 1.0e-7}}\nsil: {contact: {enabled: true}}\n", "plant.link.inertia"),
    ("sil: {contact: {enabled: true, damping: 1000.0}}\n", "sil.contact.damping"),
], ids=["spool", "chamber", "joint-inertia", "contact-damping"])
def test_each_stiff_mode_is_refused_and_blamed_on_the_value_set(in_tmp, body, field):
    over_sil(in_tmp, body)
    lines = errors(check("x.yaml"))
    assert any(line.startswith(f"x.yaml: {field}: the plant is not stable at its RK4 step: ") for line in lines), lines


def test_a_disabled_contact_does_not_count_until_a_scenario_places_it(in_tmp):
    # sil.step 2e-5 is fine without contact; a scenario placing the default contact (d_c 50) is not:
    # measured, the contact torque then chatters to 0 while the link penetrates (1e-5: 0.072 N m)
    over_sil(in_tmp, "sil: {step: 2.0e-5}\n")
    assert check("x.yaml").exit_code == 0
    write(in_tmp, "s.yaml", "name: s\nconfig: x.yaml\nduration: 1.0\nenvironment:\n"
                            "  - {at: 0.5, contact_angle_deg: -0.57}\n")
    (line,) = errors(check("s.yaml"))
    assert line.startswith("x.yaml: sil.step: the plant is not stable at its RK4 step: the joint on its end stop "
                           "and contact has ")
    assert line.endswith("(for the contact placed by s.yaml: environment.0)")
    write(in_tmp, "s.yaml", "name: s\nconfig: x.yaml\nduration: 1.0\nenvironment:\n"
                            "  - {at: 0.5, contact_angle: 3.0, damping: 5.0}\n")
    assert errors(check("s.yaml")) == [
        "s.yaml: environment.0.contact_angle: the contact must lie within the stroke, |q_c| <= 1.389 rad "
        "(got 3 rad)"]


def test_the_stability_bound_is_not_only_on_paper():
    """In a contact whose damping sets |lambda h| (lambda = d / J_c), pressed by 0.3 N m: up to the
    bound the contact torque is right; beyond RK4's limit (2.785) it is wrong, though nothing
    diverges (the push-only clamp bounds it). Measured: 0.3077 N m for |lambda h| = 1 .. 2.7,
    0.400 at 2.9, 0 at 3.5 and at 10."""
    from hal.sil import Plant

    P = load_config(SIL).model

    def contact_torque(lam_h: float) -> float:
        d_c = lam_h * P.J_c / 1e-5 - P.d_stop
        sil = SilConfig.model_validate({"step": 1e-5, "contact": {"enabled": True, "angle": 0.0, "stiffness": 50.0,
                                                                  "damping": d_c}})
        assert max(m.lam for m in modes(P, 50.0, d_c)) * 1e-5 == pytest.approx(lam_h, rel=1e-3)
        plant = Plant(P, sil)
        plant.set_external_torque(-0.3)  # press into the contact
        plant.advance(5.0, 5.0, 0.05)
        return plant.truth().tau_contact

    right = contact_torque(1.0)
    assert 0.3 < right < 0.32
    assert contact_torque(RK4_LIMIT * 0.98) == pytest.approx(right, abs=1e-3)  # accepted: right
    for beyond in (2.9, 3.5, 10.0):  # refused: wrong
        assert abs(contact_torque(beyond) - right) > 0.05, beyond


# --- property: accepted means it runs ---------------------------------------------------

# sides a field leaves open get a span wide enough to reach the cross-field checks
OPEN_SPANS = {
    "plant.gas.p_supply": (5.0e4, None), "plant.tendon.force_min": (1e-3, 1e4), "plant.tendon.force_max": (1e-3, 1e4),
    "plant.end_stop.margin": (0.0, 0.5), "sil.initial.q": (-2.0, 2.0), "sil.initial.pretension": (1e-3, 200.0),
    "sil.initial.bore_pressure": (1e3, 2.0e6), "sil.sensors.pressure_min": (0.0, 2.0e5),
    "sil.contact.angle": (-2.0, 2.0), "sil.contact.angle_deg": (-120.0, 120.0), "plant.cylinder.rod": (1e-4, None),
    "plant.cylinder.piston_mass": (0.0, None),
    "plant.link.mass": (0.0, None), "plant.link.com_distance": (0.0, None), "plant.link.gravity": (0.0, None),
    "plant.end_stop.stiffness": (0.0, None), "plant.end_stop.damping": (0.0, None),
    "sil.sensors.pressure_noise": (0.0, None), "sil.sensors.encoder_noise": (0.0, None),
    "sil.contact.stiffness": (0.0, None), "sil.contact.damping": (0.0, None),
    "watchdog.pressure_min": (0.0, 2.0e5), "watchdog.pressure_margin": (0.0, 2.0e6),
    "controller.allocation.pretension": (1e-3, 100.0), "loop.period": (None, 2e-3),
}


def _range(name: str, info) -> tuple[float, float]:
    lo = hi = None
    lo_open = hi_open = False
    for m in info.metadata:
        if isinstance(m, at.Gt):
            lo, lo_open = m.gt, True
        elif isinstance(m, at.Ge):
            lo = m.ge
        elif isinstance(m, at.Lt):
            hi, hi_open = m.lt, True
        elif isinstance(m, at.Le):
            hi = m.le
        elif isinstance(getattr(m, "func", None), Plausible):
            p = m.func
            lo = p.lo if p.lo is not None and (lo is None or p.lo >= lo) else lo
            hi = p.hi if p.hi is not None and (hi is None or p.hi <= hi) else hi
            lo_open = lo_open and p.lo is None
            hi_open = hi_open and p.hi is None
    span = OPEN_SPANS.get(name, (None, None))
    lo = span[0] if span[0] is not None and (lo is None or span[0] > lo) else lo
    hi = span[1] if span[1] is not None and (hi is None or span[1] < hi) else hi
    assert lo is not None and hi is not None, f"{name}: give it a span in OPEN_SPANS"
    eps = 1e-9 * max(abs(lo), abs(hi), 1e-12)
    return lo + (eps if lo_open else 0.0), hi - (eps if hi_open else 0.0)


def float_fields(model: type[BaseModel], prefix: str) -> dict[str, tuple[float, float]]:
    out = {}
    for name, info in model.model_fields.items():
        ann = info.annotation
        if typing.get_origin(ann) is list or list in map(typing.get_origin, typing.get_args(ann)):
            continue  # lists (initial pressures, spool, faults): checked by the cases above
        args = typing.get_args(ann)
        sub = next((a for a in (ann, *args) if isinstance(a, type) and issubclass(a, BaseModel)), None)
        if sub is not None:
            out.update(float_fields(sub, f"{prefix}{name}."))
        elif ann is float or float in args:
            out[prefix + name] = _range(prefix + name, info)
    return out


FIELDS = {
    **float_fields(PlantConfig, "plant."),
    **{k: v for k, v in float_fields(SilConfig, "sil.").items() if k != "sil.step"},
    "loop.period": _range("loop.period", Config.model_fields["loop"].annotation.model_fields["period"]),
    "watchdog.pressure_min": OPEN_SPANS["watchdog.pressure_min"],
    "watchdog.pressure_margin": OPEN_SPANS["watchdog.pressure_margin"],
    "controller.allocation.pretension": OPEN_SPANS["controller.allocation.pretension"],
}


def test_the_sampled_fields_cover_every_physical_value():
    assert len(FIELDS) >= 50
    assert "plant.cylinder.bore" in FIELDS and "sil.initial.dq" in FIELDS and "sil.contact.damping" in FIELDS
    assert FIELDS["plant.cylinder.bore"] == (1e-3, 0.2)


def sample(rng: random.Random, lo: float, hi: float, where: str | None = None) -> float:
    if where == "lo":
        return lo
    if where == "hi":
        return hi
    if lo > 0 and hi / lo > 100:
        return math.exp(rng.uniform(math.log(lo), math.log(hi)))
    return rng.uniform(lo, hi)


def set_path(d: dict, dotted: str, value) -> None:
    *parents, leaf = dotted.split(".")
    for p in parents:
        d = d.setdefault(p, {})
    d[leaf] = value


def sampled_configs(seed: int = 8, n_random: int = 300):
    """Every field at each of its bounds alone, then random points in 1-3 fields at once."""
    rng = random.Random(seed)
    names = sorted(FIELDS)
    for name in names:
        for where in ("lo", "hi"):
            yield {name: sample(rng, *FIELDS[name], where)}
    for _ in range(n_random):
        picks = rng.sample(names, rng.choice((1, 2, 3)))
        yield {k: sample(rng, *FIELDS[k], rng.choice(("lo", "hi", None, None, None))) for k in picks}


def build(values: dict, rng: random.Random) -> dict:
    data: dict = {"driver": "sil"}
    for k, v in values.items():
        set_path(data, k, v)
    period = values.get("loop.period", 4e-4)
    # sil.step divides the period: mostly near the shipped 10 us, now and then anything from 1 to 80 sub-steps
    n = max(1, round(period / 1e-5)) if rng.random() < 0.7 else rng.choice((1, 2, 5, 10, 20, 40, 80))
    set_path(data, "sil.step", period / max(n, math.ceil(period / 1e-3 - 1e-9)))
    set_path(data, "sil.contact.enabled", rng.random() < 0.5)
    return data


LINE = re.compile(r"cfg\.yaml: ([^\s:]+|top level): \S.*")


def test_accepted_configs_start_and_run(in_tmp):
    rng = random.Random(1)
    f = in_tmp / "cfg.yaml"
    accepted = refused = 0
    refusals: dict[str, int] = {}
    for values in sampled_configs():
        data = build(values, rng)
        f.write_text(yaml.safe_dump(data))
        try:
            cfg = load_config(f)
        except ConfigError as e:
            refused += 1
            assert e.lines and all(LINE.fullmatch(line) and "\n" not in line for line in e.lines), (values, e.lines)
            for line in e.lines:
                key = line.split(": ")[1]
                refusals[key] = refusals.get(key, 0) + 1
            continue
        accepted += 1
        try:
            run_cycles(cfg)
        except Exception as e:  # pragma: no cover - the report is the point
            raise AssertionError(f"accepted but does not run: {values}: {type(e).__name__}: {e}") from e
    print(f"{accepted} accepted and run, {refused} refused; refusals by field: {refusals}")
    assert accepted >= 0.3 * (accepted + refused)  # the test is not vacuous
    assert refused >= 0.1 * (accepted + refused)


def test_model_params_of_every_accepted_bound_are_finite(tmp_path):
    # the OverflowError of bore 1e200 came from ModelParams: at every bound, every number is finite
    for name, (lo, hi) in FIELDS.items():
        if not name.startswith("plant."):
            continue
        for v in (lo, hi):
            data: dict = {}
            set_path(data, name.removeprefix("plant."), v)
            try:
                pc = PlantConfig.model_validate(data)
            except ValueError:
                continue
            P = ModelParams.from_config(pc)
            assert all(math.isfinite(x) for x in P if isinstance(x, float)), (name, v)


def test_check_config_shows_the_stability_margin(monkeypatch):
    monkeypatch.chdir(ROOT)
    r = check("config/sil.yaml")
    assert r.exit_code == 0, r.output
    assert ("  stability   |lambda h| <= 0.24 (chamber pressure at dead volume), 1.7 in contact (k_c 50, d_c 50); "
            "RK4 needs < 2.5") in r.stdout.splitlines()


def test_plant_from_config_makes_the_same_checks(in_tmp):
    from hal.sil import Plant

    over_sil(in_tmp, "sil: {initial: {pretension: 2.0}}\n")
    with pytest.raises(ConfigError) as ei:
        Plant.from_config("x.yaml")
    assert ei.value.lines == [REPRODUCED["initial-pretension-below-the-tension-range"][1][0]]
