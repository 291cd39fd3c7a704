"""The report of `pneuctl reproduce` in Markdown, and the README's copy of its results block.

report.md holds the results block (`render_results`: the chains, the table, the paper's
sources), the figures with their captions and the list of runs. `update_readme` puts the
same results block into the README between its markers, so the README shows what the code
measures.
"""

from __future__ import annotations

import os
import textwrap
from pathlib import Path
from typing import Any

import yaml

from hal.boundedread import UnreadableFile, read_text
from hal.configfile import ConfigError
from pneuctl.experiments.metrics import REGAIN_BAND
from pneuctl.experiments.reproduce.chains import CHAINS, PAPER_CHAIN
from pneuctl.experiments.reproduce.figures import FIG_LOSS, FIG_RESPONSE, FIG_STEP, FIG_TRACKING
from pneuctl.experiments.reproduce.results import ROWS, SOURCES
from pneuctl.recording.outputs import write_text

MARK_BEGIN = "<!-- pneuctl reproduce: results begin (generated, do not edit by hand) -->"
MARK_END = "<!-- pneuctl reproduce: results end -->"

REPORT = "report.md"
MAX_README_BYTES = 4 << 20  # the project's README is 55 kB
REPORT_FILES = (REPORT, FIG_TRACKING, FIG_RESPONSE, FIG_LOSS, FIG_STEP)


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
    try:
        text = read_text(p, "README", MAX_README_BYTES)
    except UnreadableFile as e:
        raise ConfigError(f"{p}: {e}") from None
    check_readme(p, text)
    head, rest = text.split(MARK_BEGIN, 1)
    _, tail = rest.split(MARK_END, 1)
    write_text(p, head + MARK_BEGIN + "\n" + block + MARK_END + tail, "--readme")


def check_readme(path: str | os.PathLike, text: str | None = None) -> None:
    """ConfigError unless `path` holds the markers once each, in order."""
    p = Path(path)
    try:
        text = read_text(p, "README", MAX_README_BYTES) if text is None else text
    except UnreadableFile as e:
        raise ConfigError(f"{p}: {e}") from None
    if text.count(MARK_BEGIN) != 1 or text.count(MARK_END) != 1 or text.index(MARK_BEGIN) > text.index(MARK_END):
        raise ConfigError(f"{p}: needs the lines {MARK_BEGIN!r} and {MARK_END!r} once each, in that order, "
                          "around the results block")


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
