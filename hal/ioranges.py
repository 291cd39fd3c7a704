"""One check of what a driver can read and write against what the joint and the watchdog need.

Every driver declares its ranges the same way (`Driver.io_ranges`, `hal.contract.IoRanges`;
the simulated plant's sensors too), so the cases below hold for each, before a run:

- the pressure inputs read beyond both of the watchdog's pressure limits: an input that
  saturates below p_supply + pressure_margin reads a chamber at supply as saturated (a fault
  a few cycles into the run) and the upper limit could never trip; one that reads nothing
  below watchdog.pressure_min could never trip the lower;
- the encoder inputs report the stroke plus the watchdog's stroke margin, or the stroke
  check could never trip;
- the pistons start inside the stroke;
- the outputs can write the safe voltages and the valve's closed centre, or no fault and no
  exit path can close the valves;
- one count of each channel is fine enough: a pressure or position step within the bounds the
  watchdog's sensor checks assume, a valve step of at most 1 % of the valve's range (a DBC
  factor typed 1.5e16 for 1.5e-4 rounded every command to the centre).

`config` is the validated root config (duck-typed: hal never imports pneuctl): `plant`,
`watchdog`, `controller_model` (the watchdog's limits come from the controller's copy).
"""

from __future__ import annotations

from typing import Any

from hal.contract import IoRanges
from hal.model.params import ModelParams

Problem = tuple[list[tuple[str | int, ...]], str]

MAX_PRESSURE_STEP = 1.0e4  # Pa: the bound of watchdog.sensors.pressure_resolution (a 7-bit converter on 10 bar)
MAX_POSITION_STEP = 1.0e-3  # m: the bound of watchdog.sensors.encoder_resolution
MIN_OUTPUT_STEPS = 100


def _locs(r: IoRanges, key: str, *more: tuple[str, ...], end: str = "") -> list[tuple[str | int, ...]]:
    """The blamed paths of a range, or of one of its ends (`blame["pressure.high"]`)."""
    paths = r.blame.get(f"{key}.{end}") if end else None
    out: list[tuple[str | int, ...]] = [tuple(p.split(".")) for p in (paths or r.blame.get(key, []))]
    return out + list(more)


def _how(r: IoRanges, key: str) -> str:
    h = r.how.get(key)
    return f"; the inputs: {h}" if h else ""


def io_problems(r: IoRanges | None, config: Any) -> list[Problem]:
    """What the declared ranges `r` cannot do for this joint and watchdog (module docstring)."""
    if r is None:
        return []
    out: list[Problem] = []
    wd = config.watchdog
    C: ModelParams = config.controller_model
    P: ModelParams = ModelParams.from_config(config.plant)
    if r.pressure is not None:
        lo, hi = r.pressure
        top = C.P_sup + wd.pressure_margin
        if hi < top:
            out.append((_locs(r, "pressure", ("watchdog", "pressure_margin"), end="high"),
                        f"the watchdog's upper pressure limit p_supply + pressure_margin = {top:g} Pa is above what "
                        f"the sensors read ({hi:g} Pa): it could never trip"
                        + (f", and a chamber at the supply {P.P_sup:g} Pa reads as saturated" if hi < P.P_sup else "")
                        + _how(r, 'pressure')))
        if wd.pressure_min <= lo:
            out.append((_locs(r, "pressure", ("watchdog", "pressure_min"), end="low"),
                        f"the watchdog's lower pressure limit {wd.pressure_min:g} Pa is not above what the sensors "
                        f"read ({lo:g} Pa): it could never trip{_how(r, 'pressure')}"))
    half = C.L / 2.0
    if r.position is not None:
        lo, hi = r.position
        edge = half + wd.stroke_margin
        if lo > -edge or hi < edge:
            out.append((_locs(r, "position", ("watchdog", "stroke_margin")),
                        f"the encoders report {lo:g} .. {hi:g} m, not beyond the stroke check's +-(L/2 + "
                        f"stroke_margin) = +-{edge:g} m: it could never trip{_how(r, 'position')}"))
    if r.start is not None:
        for i, x in enumerate(r.start):
            if abs(x) > P.L / 2.0:
                out.append((_locs(r, "start"), f"piston x{i + 1} starts at {x:g} m, outside the stroke +-L/2 = "
                                               f"+-{P.L / 2.0:g} m{_how(r, 'start')}"))
    v = config.plant.valve
    for key, most, unit, why in (
            ("pressure", MAX_PRESSURE_STEP, "Pa", "the watchdog's sensor checks assume at most that "
             "(watchdog.sensors.pressure_resolution)"),
            ("position", MAX_POSITION_STEP, "m", "the watchdog's sensor checks assume at most that "
             "(watchdog.sensors.encoder_resolution)"),
            ("output", (v.u_max - v.u_min) / MIN_OUTPUT_STEPS, "V", f"fewer than {MIN_OUTPUT_STEPS} steps across "
             f"the valve's range u_min .. u_max cannot hold a force")):
        step = r.step.get(key)
        if step is not None and step > most:
            out.append((_locs(r, key), f"one count of the {key} channels is {step:.4g} {unit}, coarser than "
                                       f"{most:g} {unit}: {why}{_how(r, key)}"))
    if r.output is not None:
        lo, hi = r.output
        for name, u in (("u1", v.safe_command[0]), ("u2", v.safe_command[1]), ("u_center", v.u_center)):
            if not lo <= u <= hi:
                what = f"the safe voltage {name} = {u:g} V (plant.valve.safe_voltage)" if name != "u_center" else \
                    f"the valve's closed centre u_center = {u:g} V"
                out.append((_locs(r, "output", ("plant", "valve", "safe_voltage" if name != "u_center" else
                                                "u_center")),
                            f"{what} lies outside what the outputs write, {lo:g} .. {hi:g} V: no fault or exit "
                            f"path could close the valves{_how(r, 'output')}"))
                break
    return out
