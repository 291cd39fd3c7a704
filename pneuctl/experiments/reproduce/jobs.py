"""The runs of `pneuctl reproduce`: one job per chain and scenario, run in a pool of processes.

Every run is an ordinary scenario run (`sim.run_scenario`) into DIR/runs/CHAIN/SCENARIO, so
its telemetry, events and metrics.json are there to check. Runs are independent and
deterministic, so they go to a pool of processes; the order in which they finish changes
nothing in the report.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pneuctl.experiments.reproduce.chains import CHAINS, QUICK, SCENARIO_DIR, SCENARIOS, load_chain_scenario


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
    if run.deviations:  # a fault or a refused command: the run is not the experiment it stands for
        raise ValueError("; ".join(run.deviations[:2]))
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


class RunFailed(Exception):
    """A run raised (a diverged plant, a full disk) or did not go as its scenario declares (a
    fault latched, a command refused): which run, and why, in one line."""


def _checked(job: Job, get: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    try:
        return get()
    except Exception as e:
        raise RunFailed(f"run {job.chain} {job.scenario} ({job.out}) failed: {type(e).__name__}: {e}") from e


def run_jobs(todo: list[Job], n_jobs: int, done: Callable[[Job, dict[str, Any]], None]) -> None:
    """Run every job, in `n_jobs` processes (1: in this one); `done(job, result)` as each one
    finishes. RunFailed for the first that raises."""
    if n_jobs == 1:
        for job in todo:
            done(job, _checked(job, lambda job=job: run_job(job)))
    else:
        import multiprocessing

        # spawn, not fork: the parent may hold threads (a test runner, numba), and a
        # forked child would inherit their locks
        with ProcessPoolExecutor(n_jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(run_job, job): job for job in todo}
            try:
                for f in as_completed(futures):
                    done(futures[f], _checked(futures[f], f.result))
            except BaseException:
                pool.shutdown(cancel_futures=True)  # the runs not started yet: not worth waiting for
                raise
