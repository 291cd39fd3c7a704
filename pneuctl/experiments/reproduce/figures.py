"""The figures of `pneuctl reproduce`'s report: tracking at every frequency, the frequency
response, the contact loss and the torque steps, both chains in each (PNG, beside report.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pneuctl.experiments.metrics import REGAIN_BAND
from pneuctl.experiments.reproduce.chains import CHAIN_TITLES, CHAINS, FREQUENCIES
from pneuctl.experiments.reproduce.jobs import Job
from pneuctl.experiments.reproduce.results import number

FIG_TRACKING = "tracking-frequencies.png"
FIG_RESPONSE = "frequency-response.png"
FIG_LOSS = "contact-loss.png"
FIG_STEP = "torque-step.png"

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
                 f"{number(m['time_to_regain_s'], '.3f')} s")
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

