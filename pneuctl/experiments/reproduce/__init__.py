"""`pneuctl reproduce`: every experiment of the paper in SIL, for two chains, in one report.

    chains.py    the experiments (shipped scenarios) and the two chains, paper and shipped
    jobs.py      one run per chain and scenario, and the pool of processes they run in
    results.py   the table's rows: the paper's values, their sources, the measured cells
    report.py    report.md and the README's results block (Markdown)
    figures.py   the report's figures
    outdir.py    the report's directory: an old report refused, stale runs removed

Every run is an ordinary scenario run into DIR/runs/CHAIN/SCENARIO; every number of the
report is computed from the metrics those runs computed from their own telemetry.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pneuctl.experiments.reproduce.chains import CHAINS, SCENARIO_DIR
from pneuctl.experiments.reproduce.figures import write_figures
from pneuctl.experiments.reproduce.jobs import Job, jobs_for, run_jobs
from pneuctl.experiments.reproduce.outdir import check_out_dir, remove_stale_runs
from pneuctl.experiments.reproduce.report import REPORT, REPORT_FILES, render_report
from pneuctl.experiments.scenario import load_scenario
from pneuctl.recording.directory import RecordingDir
from pneuctl.recording.outputs import write_text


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
        remove_stale_runs(out, {j.out for j in todo})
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

        run_jobs(todo, n_jobs, report)
        results: dict[str, Any] = {"quick": quick, "runs": {c: {} for c in CHAINS}, "jobs": todo, "info": {}}
        for job in todo:  # in the jobs' order, not the finishing order
            results["runs"][job.chain][job.scenario] = done[job]["metrics"]
            results["info"][(job.chain, job.scenario)] = done[job]
        echo("figures ...")
        figures = write_figures(out, todo, results)
        write_text(out / REPORT, render_report(results, figures, out))
        echo(f"report: {out / REPORT} ({len(figures)} figures), {time.perf_counter() - t0:.0f} s")
    return results
