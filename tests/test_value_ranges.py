"""Every numeric value of a config has a range, and a limit that would switch a safety check
off is refused, not passed as ok.

The walk below visits every numeric field of the root config's schema (every section the
registry adds included) and asks for a lower and an upper bound: the schema's own (`ge`,
`gt`, `le`, `lt`), a plausible range (`hal.model.params.plausible`), or a marker that names the
cross-field check that bounds it (`derived`, `cycle_count`: pneuctl/schema/bounds.py, the
plant's and the drivers' validators). A field without is listed by its dotted path.
"""

from __future__ import annotations

import textwrap
import types
import typing
from pathlib import Path

import annotated_types as at
import pytest
from pydantic import AfterValidator, BaseModel

from hal.configfile import ConfigError
from hal.model.params import Cycles, Derived, Plausible, Unbounded
from pneuctl.config import config_model, load_config
from pneuctl.experiments.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]
SIL = ROOT / "config" / "sil.yaml"

# fields that are numbers but no quantity, each with the reason it needs no range
NOT_QUANTITIES: dict[str, str] = {}


def _numeric(tp) -> bool:
    if tp in (int, float):
        return True
    args = typing.get_args(tp)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return any(_numeric(a) for a in args if a is not type(None))
    if origin in (tuple, list):
        return bool(args) and all(_numeric(a) for a in args if a is not Ellipsis)
    return False


def _models(tp):
    """The BaseModel classes inside an annotation (Optional, list of, ...)."""
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        yield tp
        return
    for a in typing.get_args(tp):
        yield from _models(a)


def _bounds(metadata) -> tuple[bool, bool]:
    lo = hi = False
    for m in metadata:
        if isinstance(m, (at.Ge, at.Gt)):
            lo = True
        elif isinstance(m, (at.Le, at.Lt)):
            hi = True
        elif isinstance(m, at.Interval):
            lo = lo or m.ge is not None or m.gt is not None
            hi = hi or m.le is not None or m.lt is not None
        elif isinstance(m, AfterValidator) and isinstance(m.func, Plausible):
            lo = lo or m.func.lo is not None
            hi = hi or m.func.hi is not None
        elif isinstance(m, Derived):
            lo, hi = lo or m.lower, hi or m.upper
        elif isinstance(m, Cycles):
            hi = True
        elif isinstance(m, Unbounded):  # a declared reason stands for the missing bound
            lo = hi = True
    return lo, hi


def _inner_metadata(tp) -> list:
    """Metadata of Annotated types inside the annotation (list[Annotated[int, Field(ge=0)]])."""
    out = []
    if typing.get_origin(tp) is typing.Annotated:
        out += list(tp.__metadata__)
    for a in typing.get_args(tp):
        if not isinstance(a, (str, int, float)):
            out += _inner_metadata(a)
    return out


def unbounded_fields(model: type[BaseModel], prefix: str = "", seen: set | None = None) -> list[str]:
    seen = set() if seen is None else seen
    out = []
    for name, f in model.model_fields.items():
        path = f"{prefix}{name}"
        tp = f.annotation
        for sub in _models(tp):
            if sub not in seen:  # once per model: a segment holds segments
                seen.add(sub)
                out += unbounded_fields(sub, path + ".", seen)
        if not _numeric(tp):
            continue
        lo, hi = _bounds(f.metadata)
        ilo, ihi = _bounds(_inner_metadata(tp))  # list[Annotated[int, Field(...)]], tuple[Volts, Volts]
        lo, hi = lo or ilo, hi or ihi
        if not (lo and hi) and path not in NOT_QUANTITIES:
            out.append(f"{path} ({' and '.join(w for w, ok in (('no lower', lo), ('no upper', hi)) if not ok)} bound)")
    return out


def test_every_numeric_field_of_the_config_schema_has_both_bounds():
    missing = unbounded_fields(config_model())
    assert not missing, "numeric config fields without a range:\n  " + "\n  ".join(missing)


def test_every_numeric_field_of_the_scenario_schema_has_both_bounds():
    missing = unbounded_fields(Scenario)
    assert not missing, "numeric scenario fields without a range:\n  " + "\n  ".join(missing)


def test_a_boolean_is_no_number(tmp_path):
    # pydantic reads true as 1: kp: true would be a gain of 1
    for text in ("controller: {torque_pid: {kp: true}}\n", "watchdog: {late_cycles: false}\n",
                 "plant: {valve: {safe_voltage: [true, 5.0]}}\n"):
        _refused(tmp_path, text, "must be a number, not a boolean")


def test_the_walk_sees_the_sections_of_every_driver():
    # the walk is only as good as what it visits: the drivers' sections and nested ones
    fields = set()

    def collect(model, prefix=""):
        for name, f in model.model_fields.items():
            fields.add(prefix + name)
            for sub in _models(f.annotation):
                collect(sub, prefix + name + ".")
    collect(config_model())
    for path in ("watchdog.late_max", "controller.torque_pid.kp", "supervisor.contact_threshold",
                 "daqmx.pressure.range", "can.sensors.p11.scale", "sil.sensors.pressure_max", "plant.tendon.force_max",
                 "watchdog.pressure_direction.window", "loop.realtime.cpus"):
        assert path in fields, path


def _cfg(tmp_path: Path, text: str):
    p = tmp_path / "c.yaml"
    p.write_text(f"extends: {SIL}\n" + textwrap.dedent(text))
    return load_config(p)


def _refused(tmp_path: Path, text: str, *needles: str) -> str:
    with pytest.raises(ConfigError) as e:
        _cfg(tmp_path, text)
    assert len(e.value.lines) >= 1
    line = next((x for x in e.value.lines if all(n in x for n in needles)), None)
    assert line is not None, (needles, e.value.lines)
    assert "\n" not in line
    return line


@pytest.mark.parametrize("text, needles", [
    ("watchdog: {stroke_margin: 1.0}\n", ("watchdog.stroke_margin", "below half the stroke, 0.025 m", "got 1")),
    ("watchdog: {late_max: 1.0e+9}\n", ("watchdog.late_max", "must be <= 10 (got 1000000000)")),
    ("watchdog: {clear_cycles: 1000000000000}\n", ("watchdog.clear_cycles",)),
    ("watchdog: {clear_cycles: 100000}\n",
     ("watchdog.clear_cycles", "at most 25000 cycles, 10 s", "got 100000 = 40 s")),
    ("watchdog: {transient_cycles: 1000000000}\n", ("watchdog.transient_cycles",)),
    ("watchdog: {transient_cycles: 5000}\n", ("watchdog.transient_cycles", "at most 2500 cycles, 1 s")),
    ("watchdog: {transient_max: 1000000000}\n", ("watchdog.transient_max", "10000")),
    ("watchdog: {transient_max: 5000}\n", ("watchdog.transient_max", "at most the 2500 cycles of transient_window")),
    ("watchdog: {stale_cycles: 1000000000000}\n", ("watchdog.stale_cycles",)),
    ("watchdog: {stale_cycles: 1000}\n", ("watchdog.stale_cycles", "at most 250 cycles, 0.1 s")),
    ("watchdog: {late_cycles: 100000}\n", ("watchdog.late_cycles", "at most 25000 cycles")),
    ("watchdog: {pressure_stuck: {cycles: 5000}}\n", ("watchdog.pressure_stuck.cycles", "at most 2500 cycles")),
    ("watchdog: {stop_delay: 1.0e+6}\n", ("watchdog.stop_delay", "must be <= 10")),
    ("watchdog: {transient_window: 1.0e+6}\n", ("watchdog.transient_window", "must be <= 60")),
    ("controller: {torque_pid: {kp: 1.0e+9}}\n", ("controller.torque_pid.kp", "must be below 2 / (K_O Ts) = 125")),
    ("controller: {torque_pid: {kd: 10}}\n", ("controller.torque_pid.kd", "2 / (K_O Ts)")),
    ("controller: {torque_pid: {ki: 1.0e+9}}\n", ("controller.torque_pid.ki", "at most 1 / Ts = 2500")),
    ("controller: {observer: {gain: 1.0e+9}}\n", ("controller.observer.gain", "at most 0.5 / Ts = 1250")),
    ("controller: {estimator: {velocity_cutoff: 5000}}\n", ("controller.estimator.velocity_cutoff", "1250 Hz")),
    ("controller: {tank: {initial: 100, upper: 100}}\n", ("controller.tank.upper", "the work the cylinders")),
    ("controller: {force: {surface_gain: 1.0e+9}}\n", ("controller.force.surface_gain", "at most 2500")),
    ("controller: {force: {switching_gain: 1.0e+9}}\n", ("controller.force.switching_gain", "at most 72500")),
    ("controller: {force: {boundary_layer: 100}}\n", ("controller.force.boundary_layer", "at most 29")),
    ("controller: {force: {integral_gain: 1.0e+12}}\n", ("controller.force.integral_gain", "at most 1.5625e+06")),
    ("supervisor: {contact_threshold: 0.6}\n", ("supervisor.contact_threshold", "below tau_max = 0.522", "got 0.6")),
    ("supervisor: {fade_rate: 1.0e+9}\n", ("supervisor.fade_rate", "at most 5 / Ts = 12500")),
    ("supervisor: {hold_time: 1.0e+9}\n", ("supervisor.hold_time", "must be <= 60")),
    ("supervisor: {epsilon: 3}\n", ("supervisor.epsilon", "must be <= 0.1")),
])
def test_limits_that_switch_a_check_off_are_refused(tmp_path, text, needles):
    _refused(tmp_path, text, *needles)


def test_cycle_bounds_follow_the_loop_period(tmp_path):
    # 250 cycles are 0.1 s at 0.4 ms but 0.5 s at 2 ms: the bound is a time
    _cfg(tmp_path, "watchdog: {stale_cycles: 250}\n")
    _refused(tmp_path, "loop: {period: 2.0e-3}\nsil: {step: 1.0e-5}\nwatchdog: {stale_cycles: 250}\n",
             "watchdog.stale_cycles", "at most 50 cycles, 0.1 s at loop.period 2 ms")


def test_the_shipped_values_and_the_paper_chain_pass(tmp_path):
    # the paper's unfiltered derivative (filter 0) is still inside the Nyquist bound
    _cfg(tmp_path, "controller: {torque_pid: {derivative_filter: 0.0, feedforward: 0.0}}\n")
    for f in sorted((ROOT / "config").glob("*.yaml")):
        if f.name != "joint.yaml":
            load_config(f)


def _numeric_paths(model, prefix=(), seen=None):
    seen = set() if seen is None else seen
    for name, f in model.model_fields.items():
        p = prefix + (name,)
        if _numeric(f.annotation):
            yield p, f.annotation
            continue
        for sub in _models(f.annotation):
            if sub not in seen:
                seen.add(sub)
                yield from _numeric_paths(sub, p, seen)


# the smallest item of a list of sections, to put one field of it into
ITEMS = {("sil", "faults"): {"at": "0.1", "kind": "spike", "channel": "p11"},
         ("can", "emulator", "faults"): {"at": "0.1", "kind": "delay"}}
BASES = {"daqmx": ROOT / "config" / "rig.yaml", "can": ROOT / "config" / "can-sil.yaml"}


def _field(path):
    model = config_model()
    for k in path[:-1]:
        model = next(_models(model.model_fields[k].annotation))
    return model.model_fields[path[-1]]


def test_huge_values_are_refused_in_one_line_for_every_numeric_field(tmp_path):
    """The markers are only true if the checks they name refuse: 1e300 and -1e300 in every
    numeric field (a list's every element) are one clean line each, never ok, never a traceback."""
    accepted, other = [], []
    for path, tp in _numeric_paths(config_model()):
        for v in ("1.0e+300", "-1.0e+300"):
            if typing.get_origin(tp) in (list, tuple) or any(typing.get_origin(a) in (list, tuple)
                                                              for a in typing.get_args(tp)):
                v = f"[{v}, {v}]"
            text = v
            for i, k in reversed(list(enumerate(path[1:], 1))):
                item = ITEMS.get(path[:i])
                if item:
                    rest = "".join(f"{key}: {val}, " for key, val in item.items() if key != k)
                    text = "[{%s%s: %s}]" % (rest, k, text)
                else:
                    text = "{%s: %s}" % (k, text)
            p = tmp_path / "c.yaml"
            p.write_text(f"extends: {BASES.get(path[0], SIL)}\n{path[0]}: {text}\n")
            try:
                load_config(p)
            except ConfigError as e:
                if not all("\n" not in x for x in e.lines):
                    other.append(".".join(path))
                continue
            except Exception as e:  # noqa: BLE001 - any other exception is what this test looks for
                other.append(f"{'.'.join(path)}: {type(e).__name__}: {e}")
                continue
            if not any(isinstance(m, Unbounded) for m in _field(path).metadata):
                accepted.append(f"{'.'.join(path)} = {v}")
    assert not other, other
    assert not accepted, accepted
