"""The sensor plausibility checks (pneuctl/runtime/plausibility.py): limits
derived from the config, each detector on synthetic samples (at its limit, beyond it, and the
healthy cases it must let pass), each one switchable, a refused sample never a reference, and
in SIL: the watchdog learns every command the loop wrote, the checks' spool follows the plant's, and
the model's pressure change is the plant's. The reproduced cases of stuck sensors are in
test_stuck_sensors.py; detection times and false alarms are measured by
scripts/detector_stats.py (docs/design.md, "Sensor plausibility")."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hal.contract import SensorSample, ValveCommand
from hal.model.dynamics import chamber_pressure_rates
from hal.model.flat import flatten
from hal.model.params import ModelParams, PlantConfig
from hal.sil.config import SensorConfig
from pneuctl.config import ConfigError, load_config
from pneuctl.experiments.scenario import load_scenario
from pneuctl.experiments.sim import ScenarioScript
from pneuctl.runtime import plausibility
from pneuctl.runtime.session import Script, Session
from pneuctl.runtime.watchdog import WK, Watchdog
from pneuctl.schema import plausibility as derived
from pneuctl.schema.plausibility import SensorModel, repeat_probability
from pneuctl.schema.watchdog import WatchdogConfig, plausibility_limits, sensor_model_of

REPO = Path(__file__).resolve().parent.parent
SIL_YAML = REPO / "config" / "sil.yaml"
P = ModelParams.from_config(PlantConfig())
Ts = 4.0e-4
LSB = 1.0e6 / 65535  # the shipped pressure ADC: 0..10 bar over 16 bits
CLOSED = ValveCommand(5.0, 5.0)
TAU_ACT = P.r * (P.P_sup - P.P_atm) * (P.A1 + P.A2)  # 1.56 N m: one tendon at full pull, the other at full push


def make(**cfg) -> Watchdog:
    return Watchdog(WatchdogConfig(**cfg), P)


class Feed:
    """One cycle at a time: fresh sample indices, pressures with deterministic noise (never
    the same reading twice: that would be a stuck sensor), the command written after it."""

    def __init__(self, wd: Watchdog, cmd: ValveCommand | None = CLOSED):
        self.wd = wd
        self.k = 0
        self.cmd = cmd
        self.p = [2.0e5, 4.0e5, 2.0e5, 4.0e5]
        self.x = 0.0  # piston 2 position; piston 1 is -x (rigid tendons)

    def __call__(self, **kw) -> str | None:
        self.k += 1
        k = self.k
        n = [100.0 * ((7 * k + 3 * j) % 11 - 5) for j in range(4)]
        s = SensorSample(index=k, t_ns=k * 400_000, p11=self.p[0] + n[0], p12=self.p[1] + n[1],
                         p21=self.p[2] + n[2], p22=self.p[3] + n[3], x1=-self.x, x2=self.x)
        for name, v in kw.items():
            setattr(s, name, v)
        cause = self.wd.check_sample(s, 0, None, None, k * 400_000)
        if self.cmd is not None:
            self.wd.commanded(self.cmd)
        return cause

    def run(self, n: int, **kw) -> list[str]:
        return [c for c in (self(**kw) for _ in range(n)) if c is not None]


# --- derived limits ------------------------------------------------------------------------------


def test_limits_derived_from_the_shipped_config():
    lim = plausibility_limits(WatchdogConfig(), P, Ts)
    assert lim.tolerance == pytest.approx(3e-6)  # 3 counts, no encoder noise, rigid tendons
    a = (TAU_ACT + P.gml + TAU_ACT) / P.J_c  # actuators, gravity, an environment as strong as the actuators
    assert lim.accel == pytest.approx(a) and lim.accel == pytest.approx(10236, rel=1e-3)
    assert lim.rate_limit == pytest.approx(P.r * a * Ts ** 2 + 2e-6)  # 31.5 um
    assert lim.dither and lim.stuck_n == 6
    assert lim.dir_threshold == pytest.approx(3 * math.sqrt(2) * 1000 + 2 * LSB)  # 4.27 kPa
    assert (lim.window, lim.dir_cycles) == (25, 10)
    # the same through a config file, and what check-config prints
    wd = Watchdog.from_config(load_config(SIL_YAML))
    assert wd.checks.limits == lim


def test_stuck_cycles_meet_the_false_alarm_target():
    sm = SensorModel.resolve(None)
    n = derived.stuck_cycles(derived.PressureStuckConfig(), sm, Ts)
    per_hour = 4 * 3600 / Ts
    assert repeat_probability(n, sm) * per_hour < 1e-3 <= repeat_probability(n - 1, sm) * per_hour


def test_repeat_probability_matches_a_simulated_sensor():
    """The formula behind pressure_stuck.cycles against the SIL sensor's own quantiser, at a
    noise of 5 ADC steps (so that repeats are frequent enough to count)."""
    rng = np.random.Generator(np.random.PCG64(7))
    q, sigma = 10.0, 50.0
    sm = SensorModel(q, sigma, 1e-6, 0.0)
    n_samples = 2_000_000
    read = np.round((3.0e5 + rng.uniform(0, q) + rng.standard_normal(n_samples) * sigma) / q)
    same = read[1:] == read[:-1]
    for n, tol in ((2, 0.03), (3, 0.05), (4, 0.2)):
        run = np.all([same[i:len(same) - (n - 2) + i] for i in range(n - 1)], axis=0)
        assert run.mean() == pytest.approx(repeat_probability(n, sm), rel=tol), n


def test_limits_follow_the_sensor_model(tmp_path):
    noisy = SensorModel.resolve(None, SensorConfig(encoder_noise=1e-6, pressure_noise=200.0).noise())
    lim = plausibility_limits(WatchdogConfig(), P, Ts, noisy)
    assert lim.tolerance == pytest.approx(3e-6 + 6 * math.sqrt(2) * 1e-6)
    assert lim.rate_limit == pytest.approx(P.r * lim.accel * Ts ** 2 + 2e-6 + 6 * math.sqrt(6) * 1e-6)
    assert lim.stuck_n > 6  # less noise per ADC step: repeats are likelier, more of them are needed
    quiet = plausibility_limits(WatchdogConfig(), P, Ts,
                                SensorModel.resolve(None, SensorConfig(pressure_noise=0.0).noise()))
    assert not quiet.dither and quiet.stuck_n == 4
    # sil.sensors is what the watchdog of a SIL run assumes; watchdog.sensors wins over it
    f = tmp_path / "c.yaml"
    f.write_text(f"extends: {SIL_YAML}\nsil: {{sensors: {{pressure_noise: 200.0, encoder_noise: 1.0e-6}}}}\n")
    assert Watchdog.from_config(load_config(f)).checks.limits.tolerance == pytest.approx(lim.tolerance)
    f.write_text(f"extends: {SIL_YAML}\nsil: {{sensors: {{encoder_noise: 1.0e-6}}}}\n"
                 "watchdog: {sensors: {encoder_noise: 0.0}, encoder_consistency: {stretch: 2.0e-6}}\n")
    assert Watchdog.from_config(load_config(f)).checks.limits.tolerance == pytest.approx(5e-6)


def test_the_shipped_sensors_are_the_simulated_plants_defaults():
    assert SensorConfig().noise() == derived.SHIPPED_SENSORS
    assert SensorModel.resolve(None) == SensorModel.resolve(None, SensorConfig().noise())


@pytest.mark.parametrize("base, driver, noise", [("sil.yaml", "sil", 200.0), ("rig-sim.yaml", "daqmx-sim", 200.0),
                                                 ("can-emulated.yaml", "can-emulated", 200.0),
                                                 ("can-sil.yaml", "can", 1000.0)])
def test_the_sensors_come_from_the_driver_not_from_a_section_name(tmp_path, base, driver, noise):
    """Every simulated driver declares the simulation's sil.sensors; the can driver declares
    none, so a sil: section beside it (the emulator's plant) is not its sensors."""
    f = tmp_path / "c.yaml"
    f.write_text(f"extends: {SIL_YAML.parent / base}\nsil: {{sensors: {{pressure_noise: 200.0}}}}\n")
    cfg = load_config(f)
    assert cfg.driver == driver
    assert sensor_model_of(cfg).pressure_noise == noise
    assert sensor_model_of(cfg).pressure_resolution == derived.SHIPPED_SENSORS.pressure_resolution


def test_bad_settings_are_one_line_config_errors(tmp_path):
    f = tmp_path / "c.yaml"
    for text, where in (("watchdog: {pressure_stuck: {cycles: 1}}", "watchdog.pressure_stuck.cycles"),
                        ("watchdog: {encoder_consistency: {tolerance: 0.1}}", "watchdog.encoder_consistency.tolerance"),
                        ("watchdog: {sensors: {pressure_noise: -1}}", "watchdog.sensors.pressure_noise"),
                        ("watchdog: {encoder_rate: {enable: false}}", "watchdog.encoder_rate.enable")):
        f.write_text(f"extends: {SIL_YAML}\n{text}\n")
        with pytest.raises(ConfigError) as e:
            load_config(f)
        lines = str(e.value).splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"{f}: {where}: "), lines


# --- encoders --------------------------------------------------------------------------------------


def test_consistency_limit_is_inclusive_and_the_cause_names_both_encoders():
    f = Feed(make())
    f.x = 0.01
    assert f.run(5) == []
    assert f(x2=0.01 + 3e-6) is None  # |x1 + x2| = 3 um: at the tolerance
    cause = f(x2=0.01 + 3.5e-6)
    assert cause == "encoder_consistency: x1 + x2 = 3.5 um beyond +-3.0 um (x1 = -10.0000 mm, x2 = 10.0035 mm)"
    assert f.wd.fault == cause


def test_rate_passes_any_steady_speed_and_any_stop_but_not_a_jump():
    wd = make()
    f = Feed(wd)
    lim = wd.checks.rate_limit
    for _ in range(20):  # 0.2 mm per cycle: the piston at 0.5 m/s, the joint at 28 rad/s, steadily
        f.x += 2e-4
        assert f() is None
    f.x += 0.0  # an instant stop (a hard contact): the step shrinks, never a rate fault
    assert f() is None
    f.x += lim  # the step grows by exactly the limit: the largest acceleration
    assert f() is None
    f.x += 2.5 * lim  # grows by 1.5 limits
    cause = f()
    assert cause is not None and cause.startswith("encoder_rate: x1 moved -78.7 um in one cycle after -31.5 um "
                                                  "(growth limit 31.5 um at 1.024e+04 rad/s2)")


def test_rate_names_the_channel_that_jumped():
    f = Feed(make(encoder_consistency={"enabled": False}))
    f.run(3)
    cause = f(x2=5e-3)
    assert cause == ("encoder_rate: x2 moved 5000.0 um in one cycle after 0.0 um (growth limit 31.5 um at "
                     "1.024e+04 rad/s2)")


def test_a_refused_or_implausible_reading_is_never_a_reference():
    f = Feed(make())
    f.x = 0.002
    f.run(3)
    assert f(x1=math.nan) == "x1 is nan"
    assert f() is None  # the step from NaN is not compared, nor is the next one against it
    assert f() is None
    assert f(x1=-0.002 + 5e-3).startswith("encoder_rate: x1")  # a 5 mm glitch
    assert f() is None and f() is None  # the way back from it is no second jump
    assert f.wd.fault_count == 1


def test_a_gap_restarts_the_comparison():
    wd = make()
    f = Feed(wd)
    f.run(3)
    f.k += 10  # ten lost samples: the link moved 1 mm meanwhile
    f.x += 1e-3
    assert f() is None  # the history restarts here
    f.x += 1e-4
    assert f() is None  # the first step after it: nothing to compare its growth with
    f.x += 1e-4 + wd.checks.rate_limit * 1.01  # the next step is compared again
    assert f().startswith("encoder_rate")


# --- pressures -------------------------------------------------------------------------------------


def test_stuck_after_n_bit_identical_readings():
    f = Feed(make())
    f.run(10)
    frozen = 2.345678e5
    for _ in range(5):
        assert f(p21=frozen) is None  # five identical readings: a live sensor does that < 1e-3 times per hour
    cause = f(p21=frozen)
    assert cause == "pressure_stuck: p21 read 2.34568 bar 6 times in a row (limit 6; noise 1e+03 Pa, ADC step 15.3 Pa)"


def test_stuck_without_dither_counts_only_while_the_valve_moves_the_chamber():
    """Noise below two ADC steps: a closed chamber may read the same value for long; a repeat
    counts only while the model's flow changes the chamber by two ADC steps per cycle."""
    quiet = SensorModel.resolve(None, SensorConfig(pressure_noise=0.0).noise())
    wd = Watchdog(WatchdogConfig(), P, Ts, quiet)
    f = Feed(wd, ValveCommand(10.0, 5.0))  # valve 1 fully open: rod side from supply, bore side to exhaust
    f.p = [3.0e5, P.P_sup, 2.0e5, 4.0e5]  # the rod side is at supply already: no flow into it
    f.run(30, p12=P.P_sup)  # ... so its constant reading is no fault
    assert wd.fault is None
    causes = f.run(4, p11=3.0e5, p12=P.P_sup)  # the bore side vents at full opening and reads constant
    assert causes == ["pressure_stuck: p11 read 3.00000 bar 4 times in a row (limit 4; noise 0 Pa, ADC step 15.3 Pa)"]


def _directed(wd: Watchdog, rate: float, n: int) -> list[str]:
    """Valve 1 fully open (rod side fills, bore side vents) and p12 changing by `rate` Pa per cycle."""
    f = Feed(wd, ValveCommand(10.0, 5.0))
    f.p = [3.0e5, 3.0e5, 2.0e5, 4.0e5]
    causes = []
    for _ in range(n):
        f.p[1] += rate
        f.p[0] -= 1000.0  # the bore side vents, as it should
        c = f()
        if c is not None:
            causes.append(c)
    return causes


def test_direction_fault_when_a_pressure_moves_against_its_valve():
    wd = make()
    causes = _directed(wd, -800.0, 100)  # the rod side falls while the valve fills it
    assert causes and causes[0].startswith("pressure_direction: p12 changed -")
    assert "cycles in a row (limits 4.27 kPa, 10 cycles)" in causes[0]
    assert wd.fault == causes[0]
    assert _directed(make(), +800.0, 100) == []  # the same change with the flow is no fault


def test_a_chamber_at_its_source_is_no_evidence_of_flow():
    """A rod side filled to supply with its valve open: the readings straddle supply with the
    noise. The model at each reading predicts inflow below supply and backflow above, not
    symmetrically; the rate within the noise's bounds is 0 there, and the window's model
    change stays below the threshold (at the readings themselves it summed to +31 kPa)."""
    delta = 3 * 1000.0 / math.sqrt(2)
    args = (0.0, 0.0, 0.0, 0.0, 1.0, 0.0, P)  # pistons centred at rest, valve 1 open to supply on the rod side
    flat = (*args[:-1], flatten(P))
    assert plausibility.certain_rates(3e5, P.P_sup, 3e5, 3e5, delta, *flat)[1] == 0.0
    at = chamber_pressure_rates(3e5, P.P_sup - 1000.0, 3e5, 3e5, *args)[1]
    assert at > 1e6  # the model at a reading 1 kPa below supply: > 1 bar/s of inflow
    below = plausibility.certain_rates(3e5, P.P_sup - 20e3, 3e5, 3e5, delta, *flat)[1]
    assert 0.0 < below < chamber_pressure_rates(3e5, P.P_sup - 20e3, 3e5, 3e5, *args)[1]  # real inflow counts
    wd = make()
    f = Feed(wd, ValveCommand(10.0, 5.0))
    f.p = [1.5e5, P.P_sup, 2.0e5, 4.0e5]
    rng = np.random.Generator(np.random.PCG64(3))
    top = 0.0
    for _ in range(200):
        assert f(p12=P.P_sup + 1000.0 * float(rng.standard_normal())) is None
        top = max(top, wd.checks._sum_m[1])
    assert top < wd.checks.dir_threshold


def test_direction_is_off_until_the_loop_reports_a_command():
    wd = make()
    f = Feed(wd, cmd=None)  # a loop that never calls commanded(): the valve state is unknown
    f.p = [3.0e5, 3.0e5, 2.0e5, 4.0e5]
    for _ in range(200):
        f.p[1] -= 800.0
        assert f() is None
    assert not wd.checks.armed


CASES = {  # a fault each detector sees, with the others unable to see it
    "encoder_consistency": lambda f: f.run(3) + f.run(1, x2=2e-5),
    "encoder_rate": lambda f: f.run(3) + [f(x1=1e-3, x2=-1e-3)],
    "pressure_stuck": lambda f: f.run(3) + f.run(8, p22=4.1e5),
    "pressure_direction": None,
}


@pytest.mark.parametrize("name", list(CASES))
def test_each_detector_is_on_by_default_and_can_be_switched_off(name):
    for enabled in (True, False):
        wd = make(**{name: {"enabled": enabled}})
        if name == "pressure_direction":
            causes = _directed(wd, -800.0, 100)
        else:
            causes = [c for c in CASES[name](Feed(wd)) if c is not None]  # type: ignore[misc]
        if enabled:
            assert causes and causes[0].startswith(f"{name}: "), causes
        else:
            assert not any(c.startswith(f"{name}: ") for c in causes), causes


# --- in SIL: the loop's reports, the spool, the model ---------------------------------------------


def _session_run(tmp_path: Path, duration: float, hook, overrides: dict | None = None):
    sc = {"name": "move", "config": str(SIL_YAML), "duration": duration, "seed": 2, "overrides": overrides or {},
          "trajectory": {"start": 0.0, "segments": [{"move_to": 0.4, "duration": 0.3}, {"move_to": -0.2,
                                                                                          "duration": 0.2}]}}
    f = tmp_path / "move.yaml"
    f.write_text(json.dumps(sc))
    ls = load_scenario(f)
    script = ScenarioScript(ls, Ts, ls.config.model.tau_max)

    class Hook:
        def attach(self, session):
            script.attach(session)
            hook.attach(session)

        def __call__(self, k, t):
            script(k, t)
            hook(k, t)

    with Session.open(ls.config, realtime=False, script=Script(ls.scenario.trajectory, before_cycle=Hook())) as s:
        res = s.run(int(round(duration / Ts)))
        return s, res


def test_the_watchdog_learns_every_command_the_loop_wrote(tmp_path):
    """The step leaves each cycle's command in the watchdog's record, and takes it as what the
    valves hold once the loop says the write went through: at the start of cycle k the SIL
    valves hold the command of cycle k - 1, and the watchdog's spool model is driven by it in
    cycle k's judgement (it holds cycle k - 2's until then)."""

    class Held:
        def attach(self, session):
            self.drv = session.driver
            self.wd = session.loop.watchdog
            self.cmd: list[tuple[float, float]] = []
            self.next: list[tuple[float, float]] = []
            self.held: list[tuple[float, float]] = []

        def __call__(self, k, t):
            c, wk, x = self.drv.command, self.wd.wk, self.wd.checks.x
            self.cmd.append((c.u1, c.u2))
            self.next.append((float(wk[WK.U1_NEXT]), float(wk[WK.U2_NEXT])))
            self.held.append((float(x[plausibility.X.U1]), float(x[plausibility.X.U2])))

    hook = Held()
    s, res = _session_run(tmp_path, 0.2, hook)
    assert res.faults == [] and s.loop.watchdog.checks.armed
    assert hook.next[1:] == hook.cmd[1:]  # the command the step left is what the driver got
    assert hook.held[2:] == hook.cmd[1:-1]  # ... and what the next judgement took as held
    assert len(set(hook.cmd)) > 100  # the controller's commands, not a constant


def test_the_spool_model_follows_the_plants_spool(tmp_path):
    """Before cycle k's judgement the checks' spool is the one at cycle k - 1; the plant's
    spool at cycle k - 1 was recorded by the hook then (the same time: the sample's)."""

    class Spool:
        def attach(self, session):
            self.plant = session.driver.plant
            self.checks = session.loop.watchdog.checks
            self.prev: tuple[float, float] | None = None
            self.err = 0.0
            self.n = 0

        def __call__(self, k, t):
            if self.prev is not None:
                est = self.checks._xs
                self.err = max(self.err, abs(est[0] - self.prev[0]), abs(est[1] - self.prev[1]))
                self.n += 1
            self.prev = (float(self.plant.x[6]), float(self.plant.x[8]))

    hook = Spool()
    s, res = _session_run(tmp_path, 0.5, hook)
    assert hook.n == res.cycles - 1 and res.faults == []
    assert hook.err < 1e-9


def test_the_models_pressure_change_is_the_plants(tmp_path):
    """Noise-free pressure sensors during fast moves: over each direction window the model's
    change is the measured one within 1 % plus 4 ADC steps (measured: 0.5 % and 3 steps, from
    the quantisation of the readings and of the encoder velocity, and the midpoint rule)."""

    class Window:
        def attach(self, session):
            self.checks = session.loop.watchdog.checks
            self.sample = session.loop.sample
            self.M: list = []
            self.p: list = []

        def __call__(self, k, t):
            c = self.checks  # judged up to cycle k - 1; the sample of cycle k is read, not judged
            self.M.append(list(c._sum_m) if c._dir_live else [math.nan] * 4)
            s = self.sample
            self.p.append([s.p11, s.p12, s.p21, s.p22])

    hook = Window()
    W = 25
    s, res = _session_run(tmp_path, 0.5, hook, {"sil": {"sensors": {"pressure_noise": 0.0}}})
    assert res.faults == []
    M = np.array(hook.M)[W + 2:]  # row i: the window ending at cycle i - 1
    p = np.array(hook.p)
    D = p[W + 1:-1] - p[1:-W - 1]  # p(i - 1) - p(i - 1 - W), aligned with M
    assert M.shape == D.shape and np.all(np.isfinite(M))
    assert np.mean(np.abs(M) > 10e3) > 0.02 and np.max(np.abs(M)) > 50e3  # the moves changed pressures fast
    err = np.abs(D - M)
    assert np.all(err <= 0.01 * np.abs(M) + 4 * LSB), float(np.max(err - 0.01 * np.abs(M)))
