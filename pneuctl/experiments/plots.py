"""Paper-style figures from any recording (Fig. 7/9/11 layouts), as PNG files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pneuctl.recording.telemetry import load


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _contact_angle(meta: dict) -> float | None:
    sc = meta.get("scenario") or {}
    for e in sc.get("environment", []):
        if e.get("contact_angle") is not None:
            return e["contact_angle"]
        if e.get("contact_angle_deg") is not None:
            return float(np.radians(e["contact_angle_deg"]))
    return None


def plot_run(path: str | Path) -> list[Path]:
    """Write overview.png (Fig. 11 layout), torque.png (Fig. 7/9) and forces.png (Fig. 8)."""
    plt = _mpl()
    d = Path(path)
    tel = load(d)
    meta = tel.meta
    t = tel["t"]
    names = tel.state_names
    truth = "tau_contact" in tel
    out = []

    fig, ax = plt.subplots(5, 1, figsize=(10, 11), sharex=True,
                           gridspec_kw={"height_ratios": [3, 3, 1.5, 1.5, 1]})
    ax[0].plot(t, tel["q_d2"], label="$q_{d2}$", color="tab:blue", lw=1)
    ax[0].plot(t, tel["q_d"], label="$q_d$", color="tab:orange", lw=1)
    ax[0].plot(t, tel["q"], label="$q$", color="k", lw=1)
    qc = _contact_angle(meta)
    if qc is not None:
        ax[0].axhline(qc, color="0.3", ls="--", lw=0.8, label="$q_c$")
    ax[0].set_ylabel("angle / rad")
    ax[0].legend(loc="upper right", ncol=4, fontsize=8)
    ax[1].plot(t, tel["tau_d_f"], label=r"$\tau_{d,f}$", color="tab:blue", lw=1)
    ax[1].plot(t, tel["tau_ext_hat"], label=r"$\hat\tau_{ext}$", color="tab:red", lw=1)
    if truth:
        ax[1].plot(t, tel["tau_contact"], label=r"$\tau_{contact}$ (true)", color="k", lw=0.8, alpha=0.7)
    ax[1].plot(t, tel["tau_d"], label=r"$\tau_d$", color="tab:green", lw=0.6, alpha=0.6)
    ax[1].set_ylabel("torque / N m")
    ax[1].legend(loc="upper right", ncol=4, fontsize=8)
    ax[2].plot(t, tel["rho"], label=r"$\rho$", color="tab:purple", lw=1)
    ax[2].plot(t, tel["pid_enabled"], label="PID on", color="tab:gray", lw=1, ls="--")
    ax[2].set_ylim(-0.1, 1.1)
    ax[2].legend(loc="upper right", ncol=2, fontsize=8)
    ax[3].plot(t, tel["tank_energy"] * 1e3, color="tab:brown", lw=1)
    tank = (meta.get("config") or {}).get("controller", {}).get("tank", {})
    if "lower" in tank:
        ax[3].axhline(tank["lower"] * 1e3, color="tab:brown", ls=":", lw=0.8)
    ax[3].set_ylabel("tank / mJ")
    ax[4].step(t, tel["state"], where="post", color="k", lw=1)
    ax[4].set_yticks(sorted(names), [names[k] for k in sorted(names)], fontsize=7)
    ax[4].set_xlabel("time / s")
    title = (meta.get("scenario") or {}).get("name", d.name)
    fig.suptitle(f"{title}: position, torques, shaping, tank, state")
    fig.tight_layout()
    p = d / "overview.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    out.append(p)

    on = np.nonzero(tel["pid_enabled"])[0]
    if len(on):
        i0, i1 = on[0], on[-1]
        sel = slice(max(0, i0 - int(0.2 / (t[1] - t[0]))), min(len(t), i1 + int(0.3 / (t[1] - t[0]))))
        fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
        ax[0].plot(t[sel], tel["tau_d_f"][sel], label=r"$\tau_{d,f}$ desired", color="tab:blue")
        if truth:
            ax[0].plot(t[sel], tel["tau_contact"][sel], label=r"$\tau_{contact}$ true", color="k", lw=0.8)
        ax[0].plot(t[sel], tel["tau_ext_hat"][sel], label=r"$\hat\tau_{ext}$ observed", color="tab:red", lw=0.8)
        ax[0].set_ylabel("torque / N m")
        ax[0].legend(fontsize=8, loc="upper right")
        ax[1].plot(t[sel], tel["q"][sel], color="k", lw=1, label="$q$")
        ax[1].plot(t[sel], tel["q_d"][sel], color="tab:orange", lw=1, label="$q_d$")
        ax[1].set_ylabel("angle / rad")
        ax[1].set_xlabel("time / s")
        ax[1].legend(fontsize=8)
        mfile = d / "metrics.json"
        sub = ""
        if mfile.exists():
            m = json.loads(mfile.read_text())
            keys = ["amplitude_ratio", "phase_lag_deg", "rms_error_Nm", "overshoot_Nm", "travel_rad", "settling_time_s"]
            sub = ", ".join(f"{k} {m[k]:.3g}" for k in keys if isinstance(m.get(k), (int, float)))
        fig.suptitle(f"{title}: contact torque tracking" + (f"\n{sub}" if sub else ""), fontsize=10)
        fig.tight_layout()
        p = d / "torque.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        out.append(p)

    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for k, (a, c) in enumerate([("F_d1", "F_t1"), ("F_d2", "F_t2")]):
        ax[k].plot(t, tel[a], label=f"$F_{{d{k + 1}}}$ desired", color="tab:blue", lw=1)
        ax[k].plot(t, tel[c], label=f"$F_{{t{k + 1}}}$ from pressures", color="k", lw=0.6, alpha=0.8)
        ax[k].set_ylabel("tension / N")
        ax[k].legend(fontsize=8, loc="upper right")
    ax[1].set_xlabel("time / s")
    fig.suptitle(f"{title}: cylinder force control")
    fig.tight_layout()
    p = d / "forces.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    out.append(p)
    return out
