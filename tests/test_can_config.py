"""The CAN driver's config checks without hardware: the bus-load budget (worst-case bit stuffing,
classic CAN vs CAN FD), the DBC against the config (refused at start with one line per
problem), and what `pneuctl check-config` prints."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from click.testing import CliRunner
from dbc_files import DBC
from dbc_files import edited_dbc as _dbc

from hal.can.busload import bus_load, classic_bits, fd_bits
from hal.can.config import CanConfig
from hal.can.driver import CanDriver
from hal.configfile import ConfigError
from pneuctl.cli import main
from pneuctl.config import load_config
from pneuctl.runtime.session import Session

REPO = Path(__file__).resolve().parent.parent
Ts = 4.0e-4


def check(period: float = Ts, **can) -> list[tuple[str, str]]:
    return CanDriver.check_config(CanConfig.model_validate(can), period).errors


def test_frame_bits_by_hand():
    # classic, 8 bytes, 11-bit id: 47 + 64 + floor(97 / 4) = 135 bits (the textbook worst case)
    assert classic_bits(8) == 135
    assert classic_bits(0) == 47 + 8  # 34 stuffed bits -> 8 stuff bits
    # CAN FD, 24 bytes: nominal 17 + 4 + 13 = 34; data 5 + 192 + (53 - 4) + 4 + 21 + 7 = 278
    assert fd_bits(24) == (34, 278)
    # CAN FD, 8 bytes (CRC 17): data 5 + 64 + (21 - 4) + 4 + 17 + 6
    assert fd_bits(8) == (34, 113)


def test_classic_can_at_2_5_khz_is_refused_with_the_arithmetic():
    errs = check(fd=False, bitrate=1_000_000)
    msg = next(m for p, m in errs if "bus load" in m and p == "fd")
    assert "exceeds the budget of 70 %" in msg and "classic CAN 1 Mbit/s" in msg and "2500 Hz" in msg
    # the sum is in the message: every frame with its bits and microseconds, and the total
    load = float(re.search(r"bus load ([\d.]+) %", msg).group(1))
    assert load > 100
    assert "ValveCommand 6 B = 115 bits = 115.0 us" in msg and "SensorData[1/3] 8 B = 135 bits" in msg
    assert any("at most 8 data bytes" in m for _, m in errs)  # and why the layout needs FD anyway


def test_can_fd_1_5_mbit_is_accepted_and_the_load_is_the_sum():
    chk = CanDriver.check_config(CanConfig(fd=True, bitrate=1_000_000, data_bitrate=5_000_000), Ts)
    assert chk.errors == []
    b = bus_load([("c", 6, False), ("s", 24, False)], [("h", 4, False, 0.01)], Ts, True, 1e6, 5e6)
    c, s, h = (34 + fd_bits(6)[1] / 5), (34 + fd_bits(24)[1] / 5), (34 + fd_bits(4)[1] / 5)  # us
    assert b.load == pytest.approx((c + s) / 400 + h / 10_000)
    assert 0.3 < b.load < 0.4
    assert f"bus load {100 * b.load:.1f} %" in chk.summary[0]


def test_budget_and_rates_decide():
    assert check(budget=0.30)  # 36 % > 30 %
    assert check(data_bitrate=2_000_000) == []  # 1/2 Mbit/s: ~55 %
    assert check(data_bitrate=1_000_000)  # FD without the faster data phase: ~92 %
    assert check(period=1e-3, data_bitrate=1_000_000) == []  # ... fine at 1 kHz
    errs = dict(check(fd=False, bitrate=1_000_000, period=5e-3))  # 200 Hz classic: load fine, layout not
    assert "fd" in errs and "bus load" not in errs["fd"] and "8 data bytes" in errs["fd"]


def test_timeouts_checked_against_the_heartbeat_and_the_period():
    errs = dict(check(heartbeat_timeout=0.015))
    assert "two heartbeat periods" in errs["heartbeat_timeout"]
    errs = dict(check(period=1e-3, valve_node={"command_timeout": 1.5e-3}))
    assert "two loop periods" in errs["valve_node.command_timeout"]


def _config(tmp_path: Path, dbc: Path, driver: str = "can-emulated") -> Path:
    p = tmp_path / "cfg.yaml"
    p.write_text(f"extends: {REPO / 'config' / 'can-emulated.yaml'}\ndriver: {driver}\ncan:\n  dbc: {dbc}\n")
    return p


MISMATCHES = [
    # (what is edited, the DBC text, its replacement, the path blamed, words of the message)
    ("missing signal", " SG_ P21 : 96|16@1+", " SG_ Q21 : 96|16@1+", "frames.sensor", "has no signal P21"),
    ("wrong length", "BO_ 272 SensorData: 24 SensorNode", "BO_ 272 SensorData: 32 SensorNode",
     "frames.sensor.length", "is 32 bytes long, the config says 24"),
    ("wrong id", "BO_ 256 ValveCommand: 6 Host", "BO_ 257 ValveCommand: 6 Host", "frames.command.id",
     "has id 0x101, the config says 0x100"),
    ("missing state", '2 "TIMEOUT" 3 "FAULT"', '2 "TIMEOUT" 3 "ERROR"', "frames.heartbeat", "no value FAULT"),
    ("wrong version", 'VERSION "pneuctl-joint-1"', 'VERSION "pneuctl-joint-2"', "dbc_version",
     "the config expects 'pneuctl-joint-1'"),
    ("unaligned signal", " SG_ X1 : 128|32@1-", " SG_ X1 : 129|31@1-", "frames.sensor", "not a byte-aligned"),
]


@pytest.mark.parametrize("what,old,new,path,words", MISMATCHES, ids=[m[0] for m in MISMATCHES])
def test_a_dbc_that_does_not_match_the_config_is_refused(tmp_path, what, old, new, path, words):
    dbc = _dbc(tmp_path, old, new)
    # by the driver at start (configure), one line per problem naming the config path
    section = CanConfig(dbc=str(dbc))
    drv = CanDriver(section, Ts)
    with pytest.raises(ConfigError) as e:
        drv.configure()
    line = next(ln for ln in e.value.lines if words in ln)
    assert line.startswith(f"can.{path}: ") and "edited.dbc" in line and "\n" not in line
    drv.close()
    # and already when the config is loaded (check-config, pneuctl run), blaming the file
    with pytest.raises(ConfigError) as e:
        load_config(_config(tmp_path, dbc, driver="can"))
    assert any(f"can.{path}: " in ln and words in ln for ln in e.value.lines)


def test_the_lockstep_driver_refuses_a_mismatched_dbc_when_loaded_and_at_start(tmp_path):
    """can-emulated's own section is can: (as the can driver's), so check-config checks it too."""
    f = _config(tmp_path, _dbc(tmp_path, *MISMATCHES[0][1:3]))
    with pytest.raises(ConfigError) as e:
        load_config(f)
    assert any(ln.startswith(f"{f}: can.frames.sensor: ") and "has no signal P21" in ln for ln in e.value.lines)
    cfg = load_config(_config(tmp_path, DBC))
    bad = cfg.model_copy(update={"can": cfg.can.model_copy(update={"dbc": str(_dbc(tmp_path, *MISMATCHES[0][1:3]))})})
    with pytest.raises(ConfigError) as e:
        Session.open(bad, realtime=False)
    assert any("has no signal P21" in ln for ln in e.value.lines)


def test_a_file_that_is_no_dbc_is_one_line(tmp_path):
    bad = tmp_path / "x.dbc"
    bad.write_text("BO_ nonsense\n")
    errs = dict(check(dbc=str(bad)))
    assert errs["dbc"] == f"{bad}: line 1, column 5: not a valid DBC file (a syntax error)"
    errs = dict(check(dbc=str(tmp_path / "absent.dbc")))
    assert "file not found" in errs["dbc"]


def test_check_config_prints_the_load_and_refuses_classic():
    r = CliRunner().invoke(main, ["check-config", str(REPO / "config" / "can-sil.yaml")])
    assert r.exit_code == 0, r.output
    assert re.search(r"can +CAN FD 1/5 Mbit/s .* bus load 3\d\.\d % of a 70 % budget", r.output)
    assert "per 0.4 ms cycle ValveCommand" in r.output


def test_check_config_refuses_classic_can(tmp_path):
    p = tmp_path / "classic.yaml"
    p.write_text(f"extends: {REPO / 'config' / 'can-sil.yaml'}\ncan:\n  fd: false\n")
    r = CliRunner().invoke(main, ["check-config", str(p)])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if "bus load" in ln]
    assert len(lines) == 1 and lines[0].startswith(f"{p}: can.fd: bus load 131.0 % exceeds the budget of 70 %")
