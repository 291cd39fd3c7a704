"""`pneuctl reproduce`: every experiment of the paper in SIL, for two chains, in one report.

The experiments are the shipped scenarios of config/scenarios/ (contact loss, the 2/5/7/8 Hz
sines, the torque steps). Each runs twice:

- **paper**: the chain of the paper alone, every addition of this project switched off
  (`PAPER_CHAIN`, merged over the scenario's config);
- **shipped**: the default config as it ships.

Every run is an ordinary scenario run (`sim.run_scenario`) into DIR/runs/CHAIN/SCENARIO, so
its telemetry, events and metrics.json are there to check. The table is built from the
metrics those runs computed from their own telemetry (`sim.compute_metrics`, i.e.
metrics.py), never typed in; the paper's values and where in the paper each one is stated
are in `ROWS`. `update_readme` puts the same Markdown block into the README between its
markers, so the README shows what the code measures.

Runs are independent and deterministic, so they go to a pool of processes; the order in
which they finish changes nothing in the report.
"""

from __future__ import annotations

import math
import os
import textwrap
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hal.configfile import ConfigError, ConfigTree, deep_merge
from pneuctl.config import validate_config
from pneuctl.experiments.metrics import REGAIN_BAND
from pneuctl.experiments.scenario import LoadedScenario, Scenario, load_scenario
from pneuctl.recording.directory import RecordingDir, holds_recording

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "config" / "scenarios"

# Every addition beyond the paper, off. reference_lead and feedforward are inert here with the
# shipped defaults (the lead acts only with spool_model, feedforward defaults to 0), but they are
# pinned so that the paper chain stays the paper's if a default changes.
PAPER_CHAIN: dict[str, Any] = {"controller": {
    "torque_pid": {"derivative_filter": 0.0, "reference_filter": False, "feedforward": 0.0},
    "force": {"integral_gain": 0.0, "leak_model": False, "spool_model": False, "reference_lead": False}}}
CHAINS: dict[str, dict[str, Any]] = {"paper": PAPER_CHAIN, "shipped": {}}
CHAIN_TITLES = {"paper": "paper chain", "shipped": "shipped chain"}

FREQUENCIES = (2, 5, 7, 8)
SCENARIOS = ("contact-loss",) + tuple(f"torque-sine-{f}hz" for f in FREQUENCIES) + ("torque-step",)

# --quick: the same scenarios cut short, one frequency. Contact at ~1.4 s, the fit from ~2.4 s:
# 3.0 s leave three 5 Hz periods; the loss is at 6.0 s and the paper chain settles by 6.25 s;
# the first step is at 3.0 s.
QUICK: dict[str, float] = {"contact-loss": 6.4, "torque-sine-5hz": 3.0, "torque-step": 3.5}

MARK_BEGIN = "<!-- pneuctl reproduce: results begin (generated, do not edit by hand) -->"
MARK_END = "<!-- pneuctl reproduce: results end -->"

REPORT = "report.md"
FIG_TRACKING = "tracking-frequencies.png"
FIG_RESPONSE = "frequency-response.png"
FIG_LOSS = "contact-loss.png"
FIG_STEP = "torque-step.png"
REPORT_FILES = (REPORT, FIG_TRACKING, FIG_RESPONSE, FIG_LOSS, FIG_STEP)


def load_chain_scenario(path: str | os.PathLike, overrides: dict[str, Any]) -> LoadedScenario:
    """`load_scenario(path)` with `overrides` merged over the config after the scenario's own.

    The merged config is validated again (never patched in place), and the scenario's recorded
    `overrides` include the extra ones, so a run's telemetry header says which chain it ran.
    """
    ls = load_scenario(path)
    if not overrides:
        return ls
    t = ls.config_tree
    tree = ConfigTree(data=deep_merge(t.data, overrides), origins=t.origins, file=t.file, files=t.files)
    cfg = validate_config(tree)
    sc = Scenario.model_validate(ls.scenario.model_dump() | {"overrides": deep_merge(ls.scenario.overrides,
                                                                                      overrides)})
    return LoadedScenario(sc, cfg, ls.file, tree)


@dataclass(frozen=True)
class Job:
    chain: str
    scenario: str
    out: str
    duration: float | None  # None: the scenario's own
    figures: bool           # the per-run figures of `pneuctl plot`


def run_job(job: Job) -> dict[str, Any]:
    """One run (in a worker process): the metrics it computed from its telemetry, and its cost."""
    from pneuctl.experiments.sim import run_scenario

    ls = load_chain_scenario(SCENARIO_DIR / f"{job.scenario}.yaml", CHAINS[job.chain])
    t0 = time.perf_counter()
    run = run_scenario(ls, job.out, duration=job.duration, overwrite=True)
    figures: list[str] = []
    if job.figures:
        from pneuctl.experiments.plots import plot_run

        figures = [p.name for p in plot_run(job.out)]
    v = ls.config.plant.valve
    return {"metrics": run.metrics, "tank_lower_J": ls.config.controller.tank.lower,
            "valve_cfA_mm2": v.discharge_coefficient * v.area_max * 1e6,
            "seed": ls.config.simulation.seed, "simulated_s": job.duration or ls.scenario.duration,
            "wall_s": time.perf_counter() - t0, "figures": figures}


def jobs_for(out: Path, quick: bool) -> list[Job]:
    names = list(QUICK) if quick else list(SCENARIOS)
    return [Job(chain, name, str(out / "runs" / chain / name), QUICK.get(name) if quick else None, not quick)
            for chain in CHAINS for name in names]


def check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse (ConfigError) a DIR that holds a report, runs or figures, unless `overwrite`."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: is a file, not a directory for a report")
    if overwrite or not out.is_dir():
        return
    old = [n for n in REPORT_FILES if (out / n).exists()] + holds_recording(out)
    old += sorted(str(p.relative_to(out)) for p in _recorded_runs(out))
    if old:
        raise ConfigError(f"{out}: holds a report or recordings already ({', '.join(sorted(set(old))[:4])}"
                          + (", ..." if len(set(old)) > 4 else "")
                          + "); give --overwrite to replace them, or choose another directory")


def _recorded_runs(out: Path) -> list[Path]:
    runs = out / "runs"
    return [d for d in sorted(runs.glob("*/*")) if d.is_dir() and holds_recording(d)] if runs.is_dir() else []


def _remove_stale_runs(out: Path, keep: set[str]) -> None:
    """Remove the recordings of an earlier report that this one does not make (a full report
    after --quick keeps nothing stale; a --quick after a full one must not show old runs)."""
    for d in _recorded_runs(out):
        if str(d) in keep:
            continue
        RecordingDir.open(d, overwrite=True).close()  # removes exactly the files a run writes
        (d / ".pneuctl.lock").unlink(missing_ok=True)
        try:
            d.rmdir()
        except OSError:
            pass  # something else lives there: leave it


class RunFailed(Exception):
    """A run raised (a diverged plant, a full disk): which run, and why, in one line."""


def _checked(job: Job, get: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    try:
        return get()
    except Exception as e:
        raise RunFailed(f"run {job.chain} {job.scenario} ({job.out}) failed: {type(e).__name__}: {e}") from e


def reproduce(out: str | os.PathLike, quick: bool = False, jobs: int | None = None, overwrite: bool = False,
              echo: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the experiments, write DIR/report.md and its figures; returns the collected results.

    `results["runs"][chain][scenario]` holds each run's metrics (as metrics.json has them).
    ConfigError for a DIR that cannot take the report.
    """
    out = Path(out)
    check_out_dir(out, overwrite)
    todo = jobs_for(out, quick)
    n_jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo)))
    with RecordingDir.open(out, overwrite=True):  # one reproduce per DIR at a time; clears old figures
        for name in REPORT_FILES:
            (out / name).unlink(missing_ok=True)
        _remove_stale_runs(out, {j.out for j in todo})
        sim_total = sum(j.duration or load_scenario(SCENARIO_DIR / f"{j.scenario}.yaml").scenario.duration
                        for j in todo)
        echo(f"reproduce: {len(todo)} runs ({len(CHAINS)} chains), {sim_total:g} s simulated, "
             f"{n_jobs} process{'es' if n_jobs > 1 else ''} -> {out}")
        t0 = time.perf_counter()
        done: dict[Job, dict[str, Any]] = {}

        def report(job: Job, r: dict[str, Any]) -> None:
            done[job] = r
            err = r["metrics"].get("error")
            echo(f"  [{len(done):2d}/{len(todo)}] {job.chain:8s} {job.scenario:16s} {r['simulated_s']:5.1f} s "
                 f"simulated in {r['wall_s']:5.1f} s" + (f"  ({err})" if err else ""))

        if n_jobs == 1:
            for job in todo:
                report(job, _checked(job, lambda job=job: run_job(job)))
        else:
            import multiprocessing

            # spawn, not fork: the parent may hold threads (a test runner, numba), and a
            # forked child would inherit their locks
            with ProcessPoolExecutor(n_jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = {pool.submit(run_job, job): job for job in todo}
                try:
                    for f in as_completed(futures):
                        report(futures[f], _checked(futures[f], f.result))
                except BaseException:
                    pool.shutdown(cancel_futures=True)  # the runs not started yet: not worth waiting for
                    raise
        results: dict[str, Any] = {"quick": quick, "runs": {c: {} for c in CHAINS}, "jobs": todo, "info": {}}
        for job in todo:  # in the jobs' order, not the finishing order
            results["runs"][job.chain][job.scenario] = done[job]["metrics"]
            results["info"][(job.chain, job.scenario)] = done[job]
        echo("figures ...")
        figures = write_figures(out, todo, results)
        (out / REPORT).write_text(render_report(results, figures, out))
        echo(f"report: {out / REPORT} ({len(figures)} figures), {time.perf_counter() - t0:.0f} s")
    return results


# --- the table ---------------------------------------------------------------------------------


def _num(x: Any, fmt: str, scale: float = 1.0) -> str:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        return "n/a" if x is None else str(x)
    return format(x * scale, fmt)


def _get(runs: dict[str, dict], scenario: str, *keys: str) -> list[Any] | None:
    m = runs.get(scenario)
    if m is None:
        return None
    if "error" in m:
        return ["error: " + str(m["error"])] * len(keys)
    return [m.get(k) for k in keys]


@dataclass(frozen=True)
class Row:
    scenario: str  # the run the row is measured on; "all" for every run of the chain
    metric: str
    paper: str
    source: str    # where the paper says so (its text: the paper's figures are not in our copy)
    cell: Callable[[dict[str, dict], float], str | None]  # (runs of one chain, T_l) -> text; None: not run


def _loss_travel(runs: dict[str, dict], T_l: float) -> str | None:
    v = _get(runs, "contact-loss", "travel_rad", "travel_deg")
    return None if v is None else f"{_num(v[0], '.3f')} rad ({_num(v[1], '.1f')} deg)"


def _one(scenario: str, key: str, fmt: str, unit: str, scale: float = 1.0):
    def cell(runs: dict[str, dict], T_l: float) -> str | None:
        v = _get(runs, scenario, key)
        if v is None:
            return None
        return _num(v[0], fmt, scale) + (f" {unit}" if unit and isinstance(v[0], (int, float)) else "")
    return cell


def _catch_checks(runs: dict[str, dict], T_l: float) -> str | None:
    v = _get(runs, "contact-loss", "rho_zero_before_pid_off", "tank_min_energy_J")
    if v is None:
        return None
    rho = {True: "yes", False: "no"}.get(v[0], str(v[0]))
    return f"{rho}; tank min {_num(v[1], '.3f', 1e3)} mJ (T_l {T_l * 1e3:.3f} mJ)"


def _sine(f: int):
    def cell(runs: dict[str, dict], T_l: float) -> str | None:
        v = _get(runs, f"torque-sine-{f}hz", "amplitude_ratio", "phase_lag_deg")
        return None if v is None else f"{_num(v[0], '.3f')} / {_num(v[1], '.1f')} deg"
    return cell


def _ripple(f: int):
    def cell(runs: dict[str, dict], T_l: float) -> str | None:
        v = _get(runs, f"torque-sine-{f}hz", "residual_rms_Nm", "tension_ripple_N")
        return None if v is None else f"{_num(v[0], '.1f', 1e3)} mN m / {_num(v[1], '.2f')} N"
    return cell


def _step(runs: dict[str, dict], T_l: float) -> str | None:
    v = _get(runs, "torque-step", "overshoot_Nm", "rise_time_s")
    return None if v is None else f"{_num(v[0], '.3f')} N m / {_num(v[1], '.1f', 1e3)} ms"


def _passive(runs: dict[str, dict], T_l: float) -> str | None:
    ms = [m for m in runs.values() if "tank_balance_error_J" in m]
    if not ms:
        return None
    err = max(m["tank_balance_error_J"] for m in ms)
    above = all(m["tank_min_energy_J"] >= T_l for m in ms)
    return f"error {err:.1e} J; T >= T_l {'yes' if above else 'NO'}"


_PAPER_LOSS = "Sec. IV-D, on Fig. 11a (sim)"
_PAPER_FIG9 = "Sec. IV-C, on Fig. 9 (sim and exp.)"
ROWS: tuple[Row, ...] = (
    Row("contact-loss", "`travel_rad`: largest excursion after the loss", "0.17 rad (9.7 deg)", _PAPER_LOSS,
        _loss_travel),
    Row("contact-loss", f"`time_to_regain_s`: q back within {REGAIN_BAND:g} rad of q_d = q_c - eps", "0.13 s",
        _PAPER_LOSS, _one("contact-loss", "time_to_regain_s", ".3f", "s")),
    Row("contact-loss", f"`settling_time_s`: within {REGAIN_BAND:g} rad of q_d for good", "-", "not stated",
        _one("contact-loss", "settling_time_s", ".3f", "s")),
    Row("contact-loss", "`overshoot_ratio`: return swing past q_d / travel", "-", "not stated",
        _one("contact-loss", "overshoot_ratio", ".1f", "%", 100.0)),
    Row("contact-loss", "`rho_zero_before_pid_off`; `tank_min_energy_J`", "yes; -",
        "Sec. IV-D, on Fig. 12 (exp.); no tank energies given", _catch_checks),
    Row("torque-sine-2hz", "`amplitude_ratio` / `phase_lag_deg`", "~1 / ~0 (\"phase-less\")",
        "Sec. IV-C, on Fig. 7 upper row (sim and exp.)", _sine(2)),
    Row("torque-sine-2hz", "`residual_rms_Nm` / `tension_ripple_N`", "-", "not stated", _ripple(2)),
    Row("torque-sine-5hz", "`amplitude_ratio` / `phase_lag_deg`", "1.25 (0.125 N m) / ~0 (\"almost phase-less\")",
        _PAPER_FIG9, _sine(5)),
    Row("torque-sine-5hz", "`residual_rms_Nm` / `tension_ripple_N`", "-", "not stated", _ripple(5)),
    Row("torque-sine-7hz", "`amplitude_ratio` / `phase_lag_deg`", "higher amplitude, phase shift", _PAPER_FIG9,
        _sine(7)),
    Row("torque-sine-7hz", "`residual_rms_Nm` / `tension_ripple_N`", "-", "not stated", _ripple(7)),
    Row("torque-sine-8hz", "`amplitude_ratio` / `phase_lag_deg`", "higher amplitude, phase shift", _PAPER_FIG9,
        _sine(8)),
    Row("torque-sine-8hz", "`residual_rms_Nm` / `tension_ripple_N`", "-", "not stated", _ripple(8)),
    Row("torque-step", "`overshoot_Nm` (largest step) / `rise_time_s` (10-90 %, slowest step)", "~0.05 N m / -",
        "Sec. IV-C, on Fig. 7 lower row (sim and exp.)", _step),
    Row("all", "`tank_balance_error_J`: T(t) - T(0) vs the energy form from q_dot, Gamma, d_imp; T >= T_l",
        "passive", "Sec. III-E, the tank (17)-(22)", _passive),
)

# What the paper's text says, for the "source" column (our copy of the paper has no figure data,
# so every paper value is one the text states).
SOURCES = (
    ("Sec. IV-D, on Fig. 11a", "\"At 11.5 s a contact loss occurs, which leads to a fast position change of "
     "-0.17 rad or -9.7°, respectively. 130 ms after contact loss the angle q_c − ε is regained and the "
     "position is held in (e).\""),
    ("Sec. IV-D, on Fig. 12", "\"It is evident that the shaping function decays smoothly to zero before torque "
     "control is switched off.\" (experiment; there the deflection is 0.062 rad and the link rests after "
     "70 ms, with k_imp 0.5 on the rig)"),
    ("Sec. IV-C, on Fig. 7", "upper row, 2 Hz sines at several offsets: \"Simulations and experiments show "
     "phase-less tracking for all offsets.\" Lower row, steps: \"Both simulation and experimental results "
     "show an overshoot of ≈ 0.05 Nm.\""),
    ("Sec. IV-C, on Fig. 9", "\"Up to 5 Hz the torque is tracked almost phase-less with a slight overshoot in "
     "amplitude of 0.125 Nm. From 7 Hz on the control performance decreases in terms of higher amplitude and "
     "phase-shift.\" (0.125 N m read as the amplitude reached for the commanded 0.1 N m: ratio 1.25)"),
    ("Sec. III-E", "the energy tank keeps the control loops above force level passive; the paper gives no "
     "tank energies or bounds (ours: config/joint.yaml's controller.tank)"),
)


def _flow(d: dict[str, Any]) -> str:
    return yaml.safe_dump(d, default_flow_style=True, sort_keys=False, width=10_000).strip()


def _wrap(text: str, indent: str = "") -> str:
    # Markdown renders a paragraph the same however it is broken; broken, the README reads in a terminal
    return textwrap.fill(text, 95, subsequent_indent=indent, break_long_words=False, break_on_hyphens=False)


def render_results(results: dict[str, Any]) -> str:
    """The results block (chains, table, the paper's sources): report.md and README.md both hold it."""
    runs = results["runs"]
    info = results["info"]
    T_l = next(iter(info.values()))["tank_lower_J"]
    seeds = sorted({str(i["seed"]) for i in info.values()})
    valves = sorted({f"{i['valve_cfA_mm2']:.3f}" for i in info.values()})
    intro = (
        f"Measured in SIL (seed {', '.join(seeds)}) by `pneuctl reproduce"
        + (" --quick`: short runs, one frequency, NOT the full results" if results["quick"] else "`")
        + "; every pneuctl number is computed from the run's telemetry by `pneuctl/experiments/metrics.py`. "
        "Two chains: **paper chain** is the chain of the paper alone, every addition of pneuctl off "
        f"(`{_flow(PAPER_CHAIN)}` merged over each scenario's config); **shipped chain** is the default "
        f"config. Valve c_f A_max = {', '.join(valves)} mm^2 (config/joint.yaml, from the MPYE-5-M5 datasheet) "
        "in both. Tracking is measured on the *true* contact torque of the simulated environment against the "
        "desired one (least-squares sine fit over whole periods after 1 s of settling); a negative phase lag "
        "is a lead.")
    lines = [
        _wrap(intro),
        "",
        "| scenario | metric | paper | paper source | pneuctl, paper chain | pneuctl, shipped chain |",
        "|---|---|---|---|---|---|",
    ]
    last = None
    for row in ROWS:
        cells = [row.cell(runs[c], T_l) for c in CHAINS]
        if any(c is None for c in cells):
            continue  # not run (--quick)
        name = "" if row.scenario == last else row.scenario
        last = row.scenario
        lines.append(f"| {name} | {row.metric} | {row.paper} | {row.source} | " + " | ".join(cells) + " |")
    lines += ["", _wrap("In the paper chain an oscillation far above the drive frequency rides on the contact "
                        "torque (see the figures): the residual rows measure it, and the raw step overshoot "
                        "includes it."),
              "", "Where the paper's values come from (its text; our copy has no figure data):", ""]
    lines += [_wrap(f"- {where}: {what}", indent="  ") for where, what in SOURCES]
    return "\n".join(lines) + "\n"


def update_readme(path: str | os.PathLike, block: str) -> None:
    """Replace what stands between MARK_BEGIN and MARK_END in `path` with `block`."""
    p = Path(path)
    text = p.read_text()
    check_readme(p, text)
    head, rest = text.split(MARK_BEGIN, 1)
    _, tail = rest.split(MARK_END, 1)
    p.write_text(head + MARK_BEGIN + "\n" + block + MARK_END + tail)


def check_readme(path: str | os.PathLike, text: str | None = None) -> None:
    """ConfigError unless `path` holds the markers once each, in order."""
    p = Path(path)
    try:
        text = p.read_text() if text is None else text
    except OSError as e:
        raise ConfigError(f"{p}: cannot read it ({e.strerror})") from None
    if text.count(MARK_BEGIN) != 1 or text.count(MARK_END) != 1 or text.index(MARK_BEGIN) > text.index(MARK_END):
        raise ConfigError(f"{p}: needs the lines {MARK_BEGIN!r} and {MARK_END!r} once each, in that order, "
                          "around the results block")


# --- the report ----------------------------------------------------------------------------------


def render_report(results: dict[str, Any], figures: list[str], out: Path) -> str:
    from pneuctl import __version__

    lines = ["# The paper's experiments in SIL: paper vs pneuctl", "",
             _wrap(f"Written by `pneuctl reproduce{' --quick' if results['quick'] else ''}` (pneuctl "
                   f"{__version__}). Each run's telemetry, events, metrics.json"
                   + ("" if results["quick"] else " and figures (`pneuctl plot`)")
                   + " are in `runs/CHAIN/SCENARIO/` beside this file; the table below is computed from them."),
             "",
             "## Results", "", render_results(results)]
    captions = {  # file: (what it is, what to read in it)
        FIG_TRACKING: ("Contact-torque tracking at every frequency (paper Fig. 9)",
                       "desired and true contact torque, 1 s from the start of the fit. The observer's "
                       "estimate is drawn too: with the shipped chain's reference filter the PID makes the "
                       "*true* torque follow the command, so the estimate, which is what an operator on the rig "
                       "sees without a torque sensor, lags it by the observer's own lag."),
        FIG_RESPONSE: ("Amplitude ratio and phase lag against the frequency",
                       "of the true contact torque, both chains, with what the paper's text states."),
        FIG_LOSS: ("Contact loss (paper Fig. 11a and Fig. 12)",
                   f"the angle, the shaping function and the PID switch around the loss, both chains; the grey "
                   f"band is q_d ± {REGAIN_BAND:g} rad."),
        FIG_STEP: ("Torque steps (paper Fig. 7, lower row)",
                   "desired and true contact torque, both chains, and the first step enlarged."),
    }
    lines += ["## Figures", ""]
    for f in figures:
        title, text = captions[f]
        lines += [_wrap(f"**{title}**: {text}"), "", f"![{title}]({f})", ""]
    lines += ["## Runs", "", "| chain | scenario | simulated | directory | figures |", "|---|---|---|---|---|"]
    for job in results["jobs"]:
        i = results["info"][(job.chain, job.scenario)]
        rel = Path(job.out).relative_to(out)
        figs = ", ".join(f"[{Path(n).stem}]({rel / n})" for n in i["figures"]) or "-"
        lines.append(f"| {job.chain} | {job.scenario} | {i['simulated_s']:g} s | `{rel}/` | {figs} |")
    return "\n".join(lines) + "\n"


# --- figures ---------------------------------------------------------------------------------------

_COLORS = {"paper": "tab:orange", "shipped": "tab:blue"}
_DESIRED = {"color": "tab:red", "ls": (0, (4, 2)), "lw": 1.6, "zorder": 5}  # on top, dashed, in contrast


def _tel(job: Job):
    from pneuctl.recording.telemetry import load

    return load(job.out).cycles()


def write_figures(out: Path, todo: list[Job], results: dict[str, Any]) -> list[str]:
    from pneuctl.experiments.plots import _mpl

    plt = _mpl()
    by = {(j.chain, j.scenario): j for j in todo}
    runs = results["runs"]
    written = []
    freqs = [f for f in FREQUENCIES if ("shipped", f"torque-sine-{f}hz") in by]
    if freqs:
        _fig_tracking(plt, out / FIG_TRACKING, by, runs, freqs)
        _fig_response(plt, out / FIG_RESPONSE, runs, freqs)
        written += [FIG_TRACKING, FIG_RESPONSE]
    if ("shipped", "contact-loss") in by:
        _fig_loss(plt, out / FIG_LOSS, by, runs)
        written.append(FIG_LOSS)
    if ("shipped", "torque-step") in by:
        _fig_step(plt, out / FIG_STEP, by, runs)
        written.append(FIG_STEP)
    return written


def _fig_tracking(plt, path: Path, by: dict, runs: dict, freqs: list[int]) -> None:
    fig, axes = plt.subplots(len(CHAINS), len(freqs), figsize=(max(6.5, 3.6 * len(freqs) + 1), 3.0 * len(CHAINS) + 1.6),
                             sharey=True, squeeze=False, layout="constrained")
    for r, chain in enumerate(CHAINS):
        for c, f in enumerate(freqs):
            name = f"torque-sine-{f}hz"
            ax = axes[r][c]
            m = runs[chain][name]
            tel = _tel(by[(chain, name)])
            t = tel["t"]
            t0 = m.get("fit_start_s", float(t[0]))
            sel = (t >= t0) & (t <= t0 + 1.0)
            ts = t[sel] - t0
            ax.plot(ts, tel["tau_ext_hat"][sel], color="0.6", lw=0.8, label=r"observed $\hat\tau_{ext}$")
            ax.plot(ts, tel["tau_contact"][sel], color="k", lw=1.0, label=r"true contact torque")
            ax.plot(ts, tel["tau_d_f"][sel], label=r"desired $\tau_{d,f}$", **_DESIRED)
            if "amplitude_ratio" in m:
                ax.text(0.02, 0.03, f"amplitude ratio {m['amplitude_ratio']:.3f}\nphase lag "
                        f"{m['phase_lag_deg']:.1f} deg", transform=ax.transAxes, fontsize=8, va="bottom",
                        bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"})
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(f"{f} Hz")
            if c == 0:
                ax.set_ylabel(f"{CHAIN_TITLES[chain]}\ntorque / N m")
            if r == len(CHAINS) - 1:
                ax.set_xlabel("time from the fit start / s")
    h, lab = axes[0][0].get_legend_handles_labels()
    fig.legend(h[::-1], lab[::-1], loc="outside lower center", ncol=3, fontsize=9)
    fig.suptitle("Contact-torque tracking at every frequency (cf. paper Fig. 9)\n"
                 "paper chain (upper row) and shipped chain (lower row)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


# the paper's text at the frequencies it quantifies (Sec. IV-C): 2 Hz phase-less, 5 Hz 0.125 for 0.1
_PAPER_RESPONSE = {2: (1.0, 0.0), 5: (1.25, 0.0)}


def _fig_response(plt, path: Path, runs: dict, freqs: list[int]) -> None:
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for chain in CHAINS:
        ms = [runs[chain][f"torque-sine-{f}hz"] for f in freqs]
        ok = [(f, m) for f, m in zip(freqs, ms) if "amplitude_ratio" in m]
        x = [f for f, _ in ok]
        ax[0].plot(x, [m["amplitude_ratio"] for _, m in ok], "o-", color=_COLORS[chain], label=CHAIN_TITLES[chain])
        ax[1].plot(x, [m["phase_lag_deg"] for _, m in ok], "o-", color=_COLORS[chain], label=CHAIN_TITLES[chain])
    px = [f for f in _PAPER_RESPONSE if f in freqs]
    if px:
        kw = {"marker": "s", "ms": 9, "mfc": "none", "mec": "k", "ls": "none",
              "label": "paper's text (Sec. IV-C)"}
        ax[0].plot(px, [_PAPER_RESPONSE[f][0] for f in px], **kw)
        ax[1].plot(px, [_PAPER_RESPONSE[f][1] for f in px], **kw)
    ax[0].axhline(1.0, color="0.5", lw=0.8, ls=":")
    ax[1].axhline(0.0, color="0.5", lw=0.8, ls=":")
    ax[0].set_ylabel("amplitude ratio (true / desired)")
    ax[1].set_ylabel("phase lag / deg (negative: lead)")
    for a in ax:
        a.set_xlabel("frequency / Hz")
        a.set_xticks(freqs)
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    ax[0].set_title("amplitude")
    ax[1].set_title("phase")
    fig.suptitle("Contact-torque tracking against frequency: true contact torque vs desired")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_loss(plt, path: Path, by: dict, runs: dict) -> None:
    # the catch takes ~0.3 s, the shaping function and the PID switch act within ~20 ms of the
    # loss: one time scale each (paper Fig. 11a and Fig. 12), not one shared axis
    fig = plt.figure(figsize=(10, 8))
    grid = fig.add_gridspec(2, 2, height_ratios=[3, 2])
    ax_q = fig.add_subplot(grid[0, :])
    ax_rho = fig.add_subplot(grid[1, 0])
    ax_pid = fig.add_subplot(grid[1, 1], sharex=ax_rho)
    for chain in CHAINS:
        m = runs[chain]["contact-loss"]
        t_loss = m.get("t_loss_s")
        if t_loss is None or "travel_rad" not in m:
            continue
        tel = _tel(by[(chain, "contact-loss")])
        t = tel["t"]
        sel = (t >= t_loss - 0.1) & (t <= t_loss + 0.5)
        ts = t[sel] - t_loss
        q = tel["q_true"] if "q_true" in tel else tel["q"]
        label = (f"{CHAIN_TITLES[chain]}: travel {m['travel_rad']:.3f} rad, regained after "
                 f"{_num(m['time_to_regain_s'], '.3f')} s")
        ax_q.plot(ts, q[sel], color=_COLORS[chain], lw=1.4, label=label)
        zoom = (t >= t_loss - 0.01) & (t <= t_loss + 0.04)
        tz = (t[zoom] - t_loss) * 1e3
        # rho is evaluated only while the PID is on (the cycle records 1 otherwise): draw it there
        rho = np.where(tel["pid_enabled"][zoom] == 1, tel["rho"][zoom], np.nan)
        ax_rho.plot(tz, rho, color=_COLORS[chain], lw=1.4, label=CHAIN_TITLES[chain])
        ax_pid.step(tz, tel["pid_enabled"][zoom], where="post", color=_COLORS[chain], lw=1.4,
                    label=CHAIN_TITLES[chain])
        if chain == "shipped":  # q_d is the same held set point in both chains (q_c - eps)
            qd = tel["q_d"][sel]
            ax_q.fill_between(ts, qd - REGAIN_BAND, qd + REGAIN_BAND, color="0.85", lw=0,
                              label=f"$q_d$ ± {REGAIN_BAND:g} rad (regained, settled)")
            ax_q.plot(ts, qd, label="$q_d$ held set point", **_DESIRED)
    ax_q.set_ylabel("angle $q$ / rad")
    ax_q.set_xlabel("time from the contact loss / s")
    ax_q.set_title("the catch: angle after the loss")
    ax_q.legend(fontsize=8, loc="lower right")
    ax_rho.set_ylabel(r"shaping function $\rho$")
    ax_rho.set_title("shaping function while the PID is on (zoom)")
    ax_pid.set_ylabel("PID torque control on")
    ax_pid.set_title("PID switch (zoom)")
    ax_pid.set_yticks([0, 1], ["off", "on"])
    for a in (ax_rho, ax_pid):
        a.set_ylim(-0.1, 1.1)
        a.set_xlabel("time from the contact loss / ms")
        a.legend(fontsize=8, loc="center right")
    for a in (ax_q, ax_rho, ax_pid):
        a.axvline(0.0, color="0.3", ls=":", lw=0.8)
        a.grid(alpha=0.3)
    fig.suptitle("Contact loss, paper chain and shipped chain (cf. paper Fig. 11a and Fig. 12);\n"
                 "the dotted line is the loss")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_step(plt, path: Path, by: dict, runs: dict) -> None:
    fig, ax = plt.subplots(2, 1, figsize=(10, 7))
    first = None
    for chain in CHAINS:
        m = runs[chain]["torque-step"]
        tel = _tel(by[(chain, "torque-step")])
        t = tel["t"]
        steps = m.get("steps") or []
        if not steps:
            continue
        first = steps[0]["at_s"]
        win = (t >= first - 0.5)
        zoom = (t >= first - 0.05) & (t <= first + 0.25)
        # the paper chain's oscillation is a dense band over 6 s: thinner and lighter, so the
        # shipped chain's trace stays visible over it
        style = {"lw": 0.7, "alpha": 0.6} if chain == "paper" else {"lw": 1.4}
        for a, sel in ((ax[0], win), (ax[1], zoom)):
            a.plot(t[sel], tel["tau_contact"][sel], color=_COLORS[chain],
                   label=f"true contact torque, {CHAIN_TITLES[chain]}", **style)
        if chain == "shipped":
            for a, sel in ((ax[0], win), (ax[1], zoom)):
                a.plot(t[sel], tel["tau_d_f"][sel], label=r"desired $\tau_{d,f}$", **_DESIRED)
    for a in ax:
        a.set_ylabel("torque / N m")
        a.set_xlabel("time / s")
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="lower right")
    ax[0].set_title("all steps")
    if first is not None:
        ax[1].set_title(f"the first step (at {first:g} s) enlarged")
    fig.suptitle("Contact-torque steps, paper chain and shipped chain (cf. paper Fig. 7, lower row)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

