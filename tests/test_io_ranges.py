"""check-config's ok means the run can start: what every driver can read and write
(`Driver.io_ranges`) is checked against the supply, the watchdog's limits, the stroke and the
safe voltages by one check (hal/ioranges.py), and the DBC's signals against what the CAN
channels need (hal/can/semantics.py). Each case here was ok before and refused or faulted
only at run."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
from dbc_files import edited_dbc as _dbc

from hal import registry
from hal.configfile import ConfigError
from hal.contract import Driver, IoRanges
from pneuctl.config import load_config

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "config" / "rig.yaml"
RIG_SIM = ROOT / "config" / "rig-sim.yaml"
CAN = ROOT / "config" / "can-sil.yaml"


def cfg(tmp_path: Path, base: Path, text: str, name: str = "c.yaml"):
    p = tmp_path / name
    p.write_text(f"extends: {base}\n" + textwrap.dedent(text))
    return load_config(p)


def refused(tmp_path: Path, base: Path, text: str, *needles: str) -> str:
    with pytest.raises(ConfigError) as e:
        cfg(tmp_path, base, text)
    line = next((x for x in e.value.lines if all(n in x for n in needles)), None)
    assert line is not None, (needles, e.value.lines)
    assert "\n" not in line and "Traceback" not in line
    return line


@pytest.mark.parametrize("base", [RIG, RIG_SIM], ids=["daqmx", "daqmx-sim"])
def test_output_range_without_the_safe_voltage(tmp_path, base):
    line = refused(tmp_path, base, "daqmx: {valves: {range: [0.0, 4.0]}}\n", "daqmx.valves.range",
                   "the safe voltage u1 = 5 V", "outside what the outputs write, 0 .. 4 V")
    assert "no fault or exit path could close the valves" in line


@pytest.mark.parametrize("base", [RIG, RIG_SIM], ids=["daqmx", "daqmx-sim"])
def test_input_range_below_the_supply(tmp_path, base):
    # 0-5 V of a 0-10 V / 0-10 bar sensor reads up to 5 bar: the 7 bar supply saturates
    line = refused(tmp_path, base, "daqmx: {pressure: {range: [0.0, 5.0]}}\n", "daqmx.pressure.range",
                   "p_supply + pressure_margin = 751300 Pa is above what the sensors read (499500 Pa)")
    assert "0..5 V through daqmx.pressure.sensor" in line


def test_gauge_sensor_that_reads_nothing_below_ambient(tmp_path):
    # a gauge sensor's 0 V is p_atm: the watchdog's 0.5 bar abs lower limit can never trip
    refused(tmp_path, RIG, "daqmx: {pressure: {sensor: {reference: gauge}}}\n", "daqmx.pressure",
            "lower pressure limit 50000 Pa is not above what the sensors read")


def test_pistons_starting_outside_the_stroke_or_against_each_other(tmp_path):
    refused(tmp_path, RIG, "daqmx: {encoders: {x1: {position_at_start: 0.1}, x2: {position_at_start: -0.1}}}\n",
            "daqmx.encoders.x1.position_at_start", "piston x1 starts at 0.1 m, outside the stroke +-L/2 = +-0.025 m")
    refused(tmp_path, RIG, "daqmx: {encoders: {x1: {position_at_start: 0.001}}}\n",
            "daqmx.encoders.x2.position_at_start", "must be -x1's (-0.001 m) within one count")
    cfg(tmp_path, RIG, "daqmx: {encoders: {x1: {position_at_start: 0.001}, x2: {position_at_start: -0.001}}}\n")


def test_the_sil_sensors_go_through_the_same_check(tmp_path):
    refused(tmp_path, ROOT / "config" / "sil.yaml", "sil: {sensors: {pressure_max: 6.0e+5}}\n",
            "sil.sensors.pressure_max", "is above what the sensors read (600000 Pa): it could never trip")


@pytest.mark.parametrize("signal, old, new", [
    ("U1", "SG_ U1 : 16|16@1- (0.00015259254737998596,5)", "SG_ U1 : 16|16@1- (0,5)"),
    ("P11", "SG_ P11 : 64|16@1+ (15.259021896696423,0)", "SG_ P11 : 64|16@1+ (0,0)"),
])
def test_dbc_factor_zero_is_refused_at_check_config(tmp_path, signal, old, new):
    dbc = _dbc(tmp_path, old, new)
    refused(tmp_path, CAN, f"can: {{dbc: {dbc}}}\n", f"{signal} has factor 0")


def test_dbc_range_narrower_than_the_channel_needs(tmp_path):
    # positions up to 20 mm: the stroke check's 25 mm could never trip
    dbc = _dbc(tmp_path, 'SG_ X1 : 128|32@1- (1E-06,0) [-0.03|0.03]', 'SG_ X1 : 128|32@1- (1E-06,0) [-0.02|0.02]')
    refused(tmp_path, CAN, f"can: {{dbc: {dbc}}}\n", "the encoders report -0.02 .. 0.02 m", "+-0.025 m")
    # and through the config's scale: a pressure signal in half the units it says
    refused(tmp_path, CAN, "can: {sensors: {p21: {signal: P21, scale: 0.5}}}\n", "can.sensors",
            "is above what the sensors read (500000 Pa)")


@pytest.mark.parametrize("text, needles", [
    ("can: {valves: {u2: {signal: U1}}}\n", ("can.valves.u2.signal", "U1 is also valves.u1's signal")),
    ("can: {sensors: {p12: {signal: P11}}}\n", ("can.sensors.p12.signal", "P11 is also sensors.p11's signal")),
    ("can: {valves: {u1: {signal: Counter}}}\n", ("can.valves.u1.signal", "the ValveCommand frame's own Counter")),
    ("can: {sensors: {x1: {signal: SampleTime}}}\n", ("can.sensors.x1.signal", "frame's own SampleTime")),
])
def test_shared_signals_are_refused(tmp_path, text, needles):
    refused(tmp_path, CAN, text, *needles)


def test_every_built_in_driver_declares_its_ranges_or_simulates_them():
    # the check is only as good as the declarations: each driver with a section of its own
    # declares, the sil driver's sensors are the simulation's
    cfgs = {"daqmx": RIG, "daqmx-sim": RIG_SIM, "can": CAN, "can-emulated": ROOT / "config" / "can-emulated.yaml"}
    for name, path in cfgs.items():
        r = registry.spec(name).load_driver().io_ranges(load_config(path))
        assert isinstance(r, IoRanges) and r.pressure is not None and r.output is not None, name
    assert Driver.io_ranges(None) is None  # the contract's default declares nothing (a v2 driver)


def test_a_dbc_factor_too_coarse_for_the_channel(tmp_path):
    # a factor typed 15259254737998596 for 0.00015259254737998596: every command rounds to 5 V
    dbc = _dbc(tmp_path, "SG_ U1 : 16|16@1- (0.00015259254737998596,5)", "SG_ U1 : 16|16@1- (000015259254737998596,5)")
    refused(tmp_path, CAN, f"can: {{dbc: {dbc}}}\n", "can.valves", "one count of the output channels is 1.526e+16 V",
            "coarser than 0.1 V")
    dbc = _dbc(tmp_path, "SG_ P11 : 64|16@1+ (15.259021896696423,0)", "SG_ P11 : 64|16@1+ (15259.021896696423,0)")
    refused(tmp_path, CAN, f"can: {{dbc: {dbc}}}\n", "one count of the pressure channels is 1.526e+04 Pa")


def test_an_encoder_coarser_than_the_watchdog_assumes(tmp_path):
    refused(tmp_path, RIG, "daqmx: {encoders: {x1: {distance_per_pulse: 8.0e-3}}}\n",
            "daqmx.encoders.x1.distance_per_pulse", "one count of the position channels is 0.002 m")
