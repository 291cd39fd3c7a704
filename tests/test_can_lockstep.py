"""The CAN driver and its device emulator in one process, in lockstep (`driver: can-emulated`):
the real python-can code (virtual interface), the DBC's layouts, the driver's judgement.

The contact-loss scenario gives the same metrics as through the `sil` driver within the effect
of the frames: the sample the loop reads in cycle k was taken at cycle k-1's command (one
period old, measured here from the telemetry: exactly Ts in lockstep, 0 with sil), and the
valve voltages are quantised to 5 V / 32767 = 153 uV (the pressures and positions use the SIL
sensors' own grid, so they pass unchanged). Measured on this scenario (seed 1):

    metric                    sil        can-emulated   difference
    torque control starts     3.8764 s   3.8764 s       0
    PID off after the loss    14.4 ms    14.4 ms        0
    travel after the loss     0.1165 rad 0.1134 rad     -2.7 %
    time to regain            133.6 ms   132.0 ms       -1.6 ms
    overshoot ratio           0.0529     0.0529         < 0.001
    peak time                 37.2 ms    29.6 ms        -7.6 ms (a flat peak: where its top lies)
    held angle                -0.02856   -0.02856 rad   < 1e-6 rad
    tank limiting starts      6.0044 s   6.0048 s       +1 cycle
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hal.can.config import CanConfig
from hal.can.frames import build_layouts
from hal.contract import CycleInfo, ValveCommand
from pneuctl.config import load_config
from pneuctl.experiments.scenario import load_scenario
from pneuctl.experiments.sim import run_scenario
from pneuctl.recording.telemetry import FILE_NAME, load
from pneuctl.runtime.session import Session

REPO = Path(__file__).resolve().parent.parent
Ts = 4.0e-4


@pytest.fixture(scope="session")
def contact_loss(tmp_path_factory):
    out = tmp_path_factory.mktemp("cl")
    runs = {}
    for name, file in (("sil", "contact-loss.yaml"), ("can", "contact-loss-can.yaml")):
        ls = load_scenario(REPO / "config" / "scenarios" / file)
        runs[name] = run_scenario(ls, out / name)
    return runs


def test_contact_loss_through_can_matches_sil(contact_loss):
    s, c = contact_loss["sil"].metrics, contact_loss["can"].metrics
    assert "error" not in c and c["cycles"] == s["cycles"] == 25000
    assert contact_loss["can"].result.faults == []
    # the supervisor's decisions fall in the same cycles, or one later
    assert c["torque_control_start_s"] == pytest.approx(s["torque_control_start_s"], abs=2 * Ts)
    assert c["pid_off_after_s"] == pytest.approx(s["pid_off_after_s"], abs=2 * Ts)
    assert c["tank_limited_first_s"] == pytest.approx(s["tank_limited_first_s"], abs=2 * Ts)
    assert c["rho_zero_before_pid_off"] and s["rho_zero_before_pid_off"]
    # the catch after the loss: one period of extra measurement delay moves it by a few percent
    assert c["travel_rad"] == pytest.approx(s["travel_rad"], rel=0.05)
    assert c["time_to_regain_s"] == pytest.approx(s["time_to_regain_s"], abs=5e-3)
    assert c["overshoot_ratio"] == pytest.approx(s["overshoot_ratio"], abs=0.01)
    assert c["peak_time_s"] == pytest.approx(s["peak_time_s"], abs=0.01)
    assert c["held_angle_rad"] == pytest.approx(s["held_angle_rad"], abs=1e-4)
    assert c["final_error_rad"] == pytest.approx(s["final_error_rad"], abs=1e-4)
    # the energy tank stays exact (its balance is computed from the telemetry)
    assert abs(c["tank_balance_error_J"]) < 1e-12 and c["tank_min_energy_J"] >= 0.001 - 1e-12


def test_the_sample_is_one_cycle_old(contact_loss):
    """The timing, measured: sample time vs the cycle's time in the telemetry."""
    tel = {k: load(contact_loss[k].out / FILE_NAME).cycles() for k in ("sil", "can")}
    for k in ("sil", "can"):
        t_ns = np.rint(tel[k]["t"] * 1e9).astype(np.int64)
        age = t_ns - tel[k]["sample_t_ns"]
        if k == "sil":
            assert np.all(age == 0)
        else:
            assert age[0] == 0 and np.all(age[1:] == round(Ts * 1e9))  # taken at the previous cycle's command
    # every sample arrived: the index advances by one per cycle, nothing lost
    idx = tel["can"]["sample_index"]
    assert np.all(np.diff(idx) == 1) and tel["can"]["lost"][-1] == 0


def test_frames_carry_the_sil_sensors_grid_and_quantise_the_valves():
    layouts = build_layouts(CanConfig(), CanConfig().dbc_path())
    sn = layouts.sensor
    lsb = 1.0e6 / 65535  # the SIL pressure sensor: 16 bits over 0 .. 10 bar
    vals = {"P11": 12345 * lsb, "P12": 65535 * lsb, "P21": 0.0, "P22": 40000 * lsb, "X1": -0.012345,
            "X2": 0.024999, "Counter": 7, "CmdCounter": 6, "Status": 0, "SampleTime": 123}
    back = sn.unpack(sn.pack(vals))
    for k, v in vals.items():
        assert back[k] == pytest.approx(v, rel=1e-12, abs=1e-12), k
    c = layouts.command
    q = c.signals["U1"].factor
    assert q == pytest.approx(5.0 / 32767)
    for u in (0.0, 5.0, 10.0, 3.3333, 7.77777):
        got = c.unpack(c.pack({"U1": u, "U2": u}))["U1"]
        assert abs(got - u) <= q / 2 + 1e-15
    assert c.unpack(c.pack({"U1": 5.0}))["U1"] == 5.0  # the closed centre (the safe state) is exact
    assert c.unpack(c.pack({"U1": 12.0}))["U1"] == pytest.approx(10.0, abs=q)  # clamped, never wrapped


@pytest.fixture
def session():
    cfg = load_config(REPO / "config" / "can-emulated.yaml")
    with Session.open(cfg, realtime=False) as s:
        yield s


def test_the_node_gets_the_loop_s_commands(session):
    drv = session.driver
    session.run(250)
    emu = drv.emulator
    assert emu.state_names[emu.state] == "OPERATIONAL"
    assert emu.counts["commands"] == 250 + 2 + 1  # reset at activation, activate's safe command, 250 cycles
    assert emu.counts["command_gaps"] == 0 and emu.counts["resets"] == 1
    assert drv.diagnostics()["lost_samples"] == 0
    # after the run the driver closes: the safe command reaches the node, exactly
    session.close()
    assert emu.u == (5.0, 5.0)


def test_voltages_reach_the_node_within_half_a_count(session):
    drv = session.driver
    drv.activate()
    info = CycleInfo(index=1, deadline_ns=400_000, start_ns=400_000, period_ns=400_000, lockstep=True)
    for u in (4.2, 6.123456, 0.0, 10.0):
        drv.write(ValveCommand(u, 10.0 - u), info)
        assert abs(drv.emulator.u[0] - u) <= 5.0 / 32767 / 2 + 1e-12
        assert abs(drv.emulator.u[1] - (10.0 - u)) <= 5.0 / 32767 / 2 + 1e-12
