#!/usr/bin/env python3
"""Detection times and false alarms of the sensor plausibility checks.

Two measurements, in SIL lockstep through the same session and loop as `pneuctl sim`:

1. Detection time per detector and fault kind. A short run per case: the link at rest,
   moving (to 0.3 rad over 1 s, as in tests/test_stuck_sensors.py), or pressing on a contact
   under torque control; the fault starts at a fixed time; each detector alone (the others
   off; the watchdog's plain checks of status, range and NaN always on), then all together.
   The time is from the fault's first sample to the cycle the fault latched, in cycles
   and ms.
   Fault kinds: the SIL injector's freeze, spike, drop and nan, plus two the injector does
   not have, applied to the loop's sample by the per-cycle hook (after the read, before the
   watchdog judges it): `dead` (an encoder that reads 0 with a clean status) and `mirror`
   (a pressure that moves against the truth about its value at onset, as crossed or
   inverted wiring would).
2. False alarms: every shipped scenario (config/scenarios/**/*.yaml, injected faults removed)
   repeated with seeds 1, 2, ... until MINUTES of simulated time each, shipped noise; every
   latched fault is a false alarm. Also printed: the largest statistic each detector saw,
   as a fraction of its limit (how close the run came to a false alarm).

    .venv/bin/python scripts/detector_stats.py                 # both, 10 minutes per scenario
    .venv/bin/python scripts/detector_stats.py --minutes 1 --jobs 2
    .venv/bin/python scripts/detector_stats.py --only detect   # or: --only false, --only cost

`--only cost` prints the median compute time per cycle (watchdog and control step, the
loop's own `compute_ns`) of the contact-loss scenario with the four checks on and off,
alternating runs, so both see the same machine load.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hal.contract import SensorSample  # noqa: E402
from pneuctl.experiments.scenario import load_scenario  # noqa: E402
from pneuctl.experiments.sim import ScenarioScript  # noqa: E402
from pneuctl.runtime.session import Script, Session  # noqa: E402

DETECTORS = ("encoder_consistency", "encoder_rate", "pressure_stuck", "pressure_direction")
SIL_YAML = ROOT / "config" / "sil.yaml"
AFTER = 0.5  # s of run after the fault starts: a fault not latched by then counts as not detected

CONDITIONS: dict[str, dict[str, Any]] = {
    "rest": {"at": 0.3, "trajectory": {"start": 0.0, "segments": [{"hold": 2.0}]}},
    "moving": {"at": 0.3, "trajectory": {"start": 0.0, "segments": [{"move_to": 0.3, "duration": 1.0}]}},
    "contact": {"at": 1.0, "trajectory": {"start": 0.0, "segments": [{"move_to": -0.8, "duration": 0.2}]},
                "torque": {"offset": 0.3, "amplitude": 0.1, "frequency": 5.0},
                "overrides": {"sil": {"contact": {"enabled": True}}}},
}

# (kind, channel, extra fields of the fault, how it is made): "inject" through sil.faults,
# "hook" by the per-cycle hook
CASES: list[tuple[str, str, dict[str, Any]]] = (
    [("freeze", ch, {}) for ch in ("x1", "x2")]
    + [("freeze", ch, {"duration": 0.3}) for ch in ("p11", "p12", "p21", "p22")]
    + [("spike 5 mm", ch, {"value": 5e-3, "duration": 0}) for ch in ("x1", "x2")]
    + [("spike 20 um", ch, {"value": 2e-5, "duration": 0}) for ch in ("x1", "x2")]
    + [("spike 0.3 bar", ch, {"value": 3e4, "duration": 0}) for ch in ("p11", "p12", "p21", "p22")]
    + [("dead", ch, {}) for ch in ("x1", "x2")]
    + [("mirror", ch, {}) for ch in ("p11", "p12", "p21", "p22")]
    + [("drop", ch, {}) for ch in ("x1", "x2", "p11", "p12", "p21", "p22")]
    + [("nan", ch, {}) for ch in ("x1", "x2", "p11", "p12", "p21", "p22")]
)
PLAIN_KINDS = ("drop", "nan")  # caught by the plain checks before any detector sees the sample


class Hook:
    """The scenario's own hook, then a change of the loop's sample (kinds the injector lacks)."""

    def __init__(self, script: ScenarioScript, mutate: Callable[[SensorSample, float], None] | None):
        self.script = script
        self.mutate = mutate
        self.sample: SensorSample | None = None

    def attach(self, session: Session) -> None:
        self.script.attach(session)
        assert session.loop is not None
        self.sample = session.loop.sample

    def __call__(self, k: int, t: float) -> None:
        self.script(k, t)
        if self.mutate is not None and self.sample is not None:
            self.mutate(self.sample, t)


def _mutator(kind: str, channel: str, at: float) -> Callable[[SensorSample, float], None]:
    held: dict[str, float] = {}

    def dead(s: SensorSample, t: float) -> None:
        if t >= at - 1e-12:
            setattr(s, channel, 0.0)

    def mirror(s: SensorSample, t: float) -> None:
        if t >= at - 1e-12:
            v = getattr(s, channel)
            v0 = held.setdefault("v0", v)
            setattr(s, channel, 2.0 * v0 - v)

    return dead if kind == "dead" else mirror


def _run(sc: dict[str, Any], mutate=None, duration: float | None = None, seed: int | None = None):
    """Run a scenario dict; returns (result, watchdog peaks, limits text)."""
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"{sc['name']}.yaml"
        path.write_text(json.dumps(sc))
        ls = load_scenario(path, seed=seed)
    cfg = ls.config
    Ts = cfg.loop.period
    n = int(round((duration or ls.scenario.duration) / Ts))
    script = ScenarioScript(ls, Ts, cfg.model.tau_max)
    hook = Hook(script, mutate)
    with Session.open(cfg, realtime=False, script=Script(ls.scenario.trajectory, ls.scenario.torque, hook)) as session:
        res = session.run(n)
        assert session.loop is not None
        checks = session.loop.watchdog.checks
        return res, dict(checks.peaks), checks.describe(), Ts


def detect_case(args: tuple[str, str, str, dict[str, Any], str]) -> tuple[str, str, str, str, float | None, str]:
    """(kind, channel, condition, detector, cycles to detection or None, cause)."""
    kind, channel, cond, extra, detector = args
    c = CONDITIONS[cond]
    at = c["at"]
    wd: dict[str, Any] = {"on_fault": "stop", "stop_delay": 0.0}
    for name in DETECTORS:
        wd[name] = {"enabled": detector in ("all", name)}
    overrides = json.loads(json.dumps(c.get("overrides", {})))
    overrides["watchdog"] = wd
    sc: dict[str, Any] = {"name": f"{kind}-{channel}-{cond}".replace(" ", "_"), "config": str(SIL_YAML),
                          "duration": at + AFTER, "seed": 1, "overrides": overrides,
                          "trajectory": c["trajectory"]}
    if "torque" in c:
        sc["torque"] = c["torque"]
    mutate = None
    base = kind.split()[0]
    if base in ("dead", "mirror"):
        mutate = _mutator(base, channel, at)
    else:
        sc["faults"] = [{"at": at, "kind": base, "channel": channel, **extra}]
    res, _, _, Ts = _run(sc, mutate)
    if not res.faults:
        return kind, channel, cond, detector, None, ""
    t_f, cause = res.faults[0]
    return kind, channel, cond, detector, (t_f - at) / Ts, cause


def false_alarm_runs(args: tuple[str, float]) -> dict[str, Any]:
    """Repeat one shipped scenario with seeds 1, 2, ... for `minutes` of simulated time."""
    path, minutes = args
    base = json.loads(json.dumps(_load_yaml(Path(path))))
    base.pop("faults", None)  # injected faults are not false alarms; they are removed
    base["config"] = str((Path(path).parent / base["config"]).resolve())
    if base.get("extends"):  # relative to the scenario's own directory, not to where it runs
        ext = base["extends"]
        base["extends"] = [str((Path(path).parent / e).resolve()) for e in ext] if isinstance(ext, list) \
            else str((Path(path).parent / ext).resolve())
    total, seed, alarms, runs = 0.0, 0, [], 0
    peaks = dict.fromkeys(DETECTORS, 0.0)
    limits: list[str] = []
    t0 = time.perf_counter()
    while total < minutes * 60.0 - 1e-9:
        seed += 1
        res, pk, limits, Ts = _run(base, seed=seed)
        runs += 1
        total += res.cycles * Ts
        for t, cause in res.faults:
            alarms.append({"seed": seed, "t": t, "cause": cause})
        for k in DETECTORS:
            peaks[k] = max(peaks[k], pk[k])
    return {"scenario": base["name"], "runs": runs, "simulated_s": total, "alarms": alarms, "peaks": peaks,
            "limits": limits, "wall_s": time.perf_counter() - t0}


def cost(repeats: int = 5, seconds: float = 3.0) -> None:
    import numpy as np

    path = ROOT / "config" / "scenarios" / "contact-loss.yaml"
    base = _load_yaml(path)
    base["config"] = str((path.parent / base["config"]).resolve())
    med: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(repeats):
        for on in (True, False):
            sc = json.loads(json.dumps(base))
            wd = sc.setdefault("overrides", {}).setdefault("watchdog", {})
            for name in DETECTORS:
                wd[name] = {"enabled": on}
            if not on:  # off also means no spool model from commands and no model call
                wd["pressure_direction"] = {"enabled": False}
            with tempfile.TemporaryDirectory() as d:
                f = Path(d) / "c.yaml"
                f.write_text(json.dumps(sc))
                ls = load_scenario(f)
            cfg = ls.config
            n = int(round(seconds / cfg.loop.period))
            script = ScenarioScript(ls, cfg.loop.period, cfg.model.tau_max)
            with Session.open(cfg, realtime=False, script=Script(ls.scenario.trajectory, ls.scenario.torque, script),
                              keep_stats=n) as session:
                session.run(n)
                assert session.loop is not None
                med[on].append(float(np.median(session.loop.stats()["compute_ns"])) / 1e3)
    a, b = float(np.median(med[True])), float(np.median(med[False]))
    print(f"\ncompute per cycle (median of {repeats} runs of {seconds:g} s of contact-loss): checks on {a:.2f} us, "
          f"off {b:.2f} us, difference {a - b:.2f} us")
    print(f"  on:  {', '.join(f'{v:.2f}' for v in med[True])}\n  off: {', '.join(f'{v:.2f}' for v in med[False])}")


def _load_yaml(path: Path) -> dict[str, Any]:
    import yaml

    return yaml.safe_load(path.read_text())


def _name(cause: str) -> str:
    head = cause.split(":")[0]
    return head if head in DETECTORS else (f"plain: {cause[:40]}" if cause else "")


def _fmt(cycles: float | None, Ts: float) -> str:
    if cycles is None:
        return "-"
    return f"{cycles:.0f} ({cycles * Ts * 1e3:.1f} ms)"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0, help="simulated minutes per shipped scenario")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--only", choices=["detect", "false", "cost"], help="run one of the measurements")
    ap.add_argument("--kinds", help="comma-separated fault kinds to measure (default: all), e.g. freeze,mirror")
    ap.add_argument("--json", type=Path, help="also write the raw results here")
    a = ap.parse_args()
    Ts = 4.0e-4
    out: dict[str, Any] = {}
    if a.only == "cost":
        cost()
        return 0
    with ProcessPoolExecutor(max_workers=a.jobs) as pool:
        if a.only != "false":
            jobs = []
            for cond in CONDITIONS:
                for kind, ch, extra in CASES:
                    if a.kinds and kind.split()[0] not in a.kinds.split(","):
                        continue
                    dets = ("all",) if kind in PLAIN_KINDS else DETECTORS + ("all",)
                    jobs += [(kind, ch, cond, extra, d) for d in dets]
            t0 = time.perf_counter()
            rows = list(pool.map(detect_case, jobs, chunksize=2))
            out["detect"] = rows
            table: dict[tuple[str, str, str], dict[str, tuple[float | None, str]]] = {}
            for kind, ch, cond, det, cyc, cause in rows:
                table.setdefault((kind, ch, cond), {})[det] = (cyc, cause)
            print(f"\nDetection time, cycles (ms) from the fault's first sample to the latched fault; "
                  f"'-' = not within {AFTER:g} s ({len(rows)} runs, {time.perf_counter() - t0:.0f} s)\n")
            head = f"{'fault':<14}{'ch':<4}{'condition':<9}" + "".join(f"{d:>22}" for d in DETECTORS)
            print(head + f"{'all on':>18}  first cause")
            for (kind, ch, cond), r in table.items():
                cells = ""
                for d in DETECTORS:
                    if kind in PLAIN_KINDS:
                        cell = "plain check"
                    else:
                        cyc, cause = r[d]
                        cell = _fmt(cyc, Ts) if cyc is None or cause.startswith(d) else f"{_fmt(cyc, Ts)}*"
                    cells += f"{cell:>22}"
                cyc, cause = r["all"]
                print(f"{kind:<14}{ch:<4}{cond:<9}{cells}{_fmt(cyc, Ts):>18}  {_name(cause)}")
            print("\n* this detector alone did not fire: a plain check (range, NaN, status) did, when the "
                  "fault had driven the plant that far")
        if a.only != "detect":
            paths = sorted(str(p) for p in (ROOT / "config" / "scenarios").rglob("*.yaml"))
            t0 = time.perf_counter()
            res = list(pool.map(false_alarm_runs, [(p, a.minutes) for p in paths]))
            out["false"] = res
            print(f"\nFalse alarms over {a.minutes:g} simulated minutes per shipped scenario (seeds 1..n, shipped "
                  f"noise; {time.perf_counter() - t0:.0f} s wall)\n")
            print(f"{'scenario':<26}{'runs':>6}{'minutes':>9}{'alarms':>8}   largest statistic / limit: "
                  + ", ".join(DETECTORS))
            for r in res:
                pk = ", ".join(f"{r['peaks'][d]:.2f}" for d in DETECTORS)
                print(f"{r['scenario']:<26}{r['runs']:>6}{r['simulated_s'] / 60:>9.2f}{len(r['alarms']):>8}   {pk}")
                for al in r["alarms"][:5]:
                    print(f"    seed {al['seed']} t {al['t']:.4f} s: {al['cause']}")
            total = sum(len(r["alarms"]) for r in res)
            print(f"\ntotal false alarms: {total} in {sum(r['simulated_s'] for r in res) / 60:.1f} simulated minutes")
            if res:
                print("limits: " + "; ".join(line.split(None, 1)[1] for line in res[0]["limits"]))
    if a.json:
        a.json.write_text(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
