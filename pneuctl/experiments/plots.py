"""Paper-style figures from any recording (Fig. 7/9/11 layouts), as PNG files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hal.boundedread import UnreadableFile, read_text
from pneuctl.recording.directory import recording_inputs
from pneuctl.recording.outputs import atomic, check_outputs
from pneuctl.recording.telemetry import Telemetry, load

# the channels the figures draw: a recording of the control loop has them all
CHANNELS = ("t", "q", "q_d2", "q_d", "tau_d", "tau_ext_hat", "tau_d_f", "rho", "pid_enabled", "tank_energy",
            "state", "F_d1", "F_t1", "F_d2", "F_t2")
FIGURES = ("overview.png", "torque.png", "contact-loss-zoom.png", "forces.png")
MAX_METRICS_BYTES = 1 << 20  # metrics.json holds a few dozen numbers


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _number(v) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) else None


def _environment(meta: dict) -> list[dict]:
    """The scenario's environment events from the header; what is not an event is not drawn."""
    env = (meta.get("scenario") or {}).get("environment")
    return [e for e in env if isinstance(e, dict)] if isinstance(env, list) else []


def _contact_angle(meta: dict) -> float | None:
    for e in _environment(meta):
        if _number(e.get("contact_angle")) is not None:
            return _number(e["contact_angle"])
        if _number(e.get("contact_angle_deg")) is not None:
            return float(np.radians(_number(e["contact_angle_deg"])))
    return None


def _tank_bounds(meta: dict) -> dict[str, float]:
    tank = ((meta.get("config") or {}).get("controller") or {})
    tank = tank.get("tank") if isinstance(tank, dict) else None
    if not isinstance(tank, dict):
        return {}
    return {k: v for k in ("lower", "upper") if (v := _number(tank.get(k))) is not None}


def _metrics(path: Path) -> dict:
    """metrics.json for a figure's subtitle; {} when it is absent or not a JSON object (the
    figures do not depend on it, so a damaged one costs only the subtitle)."""
    try:
        m = json.loads(read_text(path, "metrics file", MAX_METRICS_BYTES))
    except (UnreadableFile, ValueError, RecursionError):
        return {}
    return m if isinstance(m, dict) else {}


def _save(fig, path: Path) -> None:
    with atomic(path) as f:  # a file object: savefig then takes the format from the argument, not the name
        fig.savefig(f, dpi=110, format="png")


def _step(t: np.ndarray, meta: dict) -> float:
    """The recording's sampling period: the header's, else the rows' median step (> 0)."""
    period = meta.get("period")
    if isinstance(period, (int, float)) and period > 0:
        return float(period)
    dt = np.diff(t)
    dt = dt[np.isfinite(dt) & (dt > 0)]
    return float(np.median(dt)) if len(dt) else 1.0


def plot_run(path: str | Path, tel: Telemetry | None = None) -> list[Path]:
    """Write overview.png (Fig. 11 layout), torque.png (Fig. 7/9) and forces.png (Fig. 8) into
    the recording directory `path` (`tel`: its telemetry, when the caller has read it already).
    ValueError (one line) for a recording without the channels the figures draw; ConfigError when
    a figure's name is a file the recording is made of (a symlink into it)."""
    d = Path(path)
    tel = load(d) if tel is None else tel
    missing = [c for c in CHANNELS if c not in tel]
    if missing:
        raise ValueError(f"not a recording of the control loop: no channel {', '.join(missing[:5])}"
                         + (", ..." if len(missing) > 5 else "") + " (the figures draw them)")
    inputs = [i for i in recording_inputs(d) if not i[0].endswith(".png")]
    check_outputs(inputs, [(f"figure {n}", d / n) for n in FIGURES])
    plt = _mpl()
    meta = tel.meta
    t = tel["t"]
    names = tel.state_names
    truth = "tau_contact" in tel
    out = []

    fig, ax = plt.subplots(5, 1, figsize=(10, 11), sharex=True,
                           gridspec_kw={"height_ratios": [3, 3, 1.5, 1.5, 1]})
    ax[0].plot(t, tel["q"], label="$q$", color="k", lw=1)
    ax[0].plot(t, tel["q_d2"], label="$q_{d2}$ desired trajectory", color="tab:blue", lw=1.2, ls="--", zorder=3)
    ax[0].plot(t, tel["q_d"], label="$q_d$ set point", color="tab:orange", lw=1.2, ls="--", zorder=4)
    qc = _contact_angle(meta)
    if qc is not None:
        ax[0].axhline(qc, color="0.3", ls="--", lw=0.8, label="$q_c$")
    ax[0].set_ylabel("angle / rad")
    ax[0].legend(loc="upper right", ncol=4, fontsize=8)
    ax[1].plot(t, tel["tau_d"], label=r"$\tau_d$ joint command", color="tab:green", lw=0.6, alpha=0.6)
    if truth:
        ax[1].plot(t, tel["tau_contact"], label=r"$\tau_{contact}$ (true)", color="k", lw=0.8, alpha=0.7)
    ax[1].plot(t, tel["tau_ext_hat"], label=r"$\hat\tau_{ext}$ observed (lags: observer)", color="tab:red", lw=1)
    ax[1].plot(t, tel["tau_d_f"], label=r"$\tau_{d,f}$ desired", color="tab:blue", lw=1.2, ls="--", zorder=5)
    ax[1].set_ylabel("torque / N m")
    ax[1].legend(loc="upper right", ncol=4, fontsize=8)
    ax[2].plot(t, tel["rho"], label=r"$\rho$", color="tab:purple", lw=1)
    ax[2].plot(t, tel["pid_enabled"], label="PID on", color="tab:gray", lw=1, ls="--")
    ax[2].set_ylim(-0.1, 1.1)
    ax[2].set_ylabel("shaping / PID")
    ax[2].legend(loc="upper right", ncol=2, fontsize=8)
    ax[3].plot(t, tel["tank_energy"] * 1e3, color="tab:brown", lw=1, label="tank energy T")
    tank = _tank_bounds(meta)
    if "lower" in tank:
        ax[3].axhline(tank["lower"] * 1e3, color="tab:brown", ls=":", lw=0.8, label=r"lower bound $T_l$")
    if "upper" in tank:
        ax[3].axhline(tank["upper"] * 1e3, color="tab:gray", ls=":", lw=0.8, label=r"upper bound $T_u$")
    ax[3].set_ylabel("tank / mJ")
    ax[3].legend(loc="upper right", ncol=3, fontsize=8)
    # only the states the run visits, evenly spaced, so FAULT (9) does not squeeze the rest
    seen = sorted(set(int(v) for v in np.unique(tel["state"])))
    pos = {v: i for i, v in enumerate(seen)}
    ax[4].step(t, [pos[int(v)] for v in tel["state"]], where="post", color="k", lw=1)
    ax[4].set_yticks(range(len(seen)), [names.get(k, str(k)) for k in seen], fontsize=7)
    ax[4].set_ylim(-0.5, len(seen) - 0.5)
    ax[4].set_ylabel("state")
    ax[4].set_xlabel("time / s")
    title = (meta.get("scenario") or {}).get("name", d.name)
    title = title if isinstance(title, str) else d.name
    fig.suptitle(f"{title}: angle, torques, shaping function, energy tank and supervisor state")
    fig.tight_layout()
    p = d / "overview.png"
    _save(fig, p)
    plt.close(fig)
    out.append(p)

    on = np.nonzero(tel["pid_enabled"])[0]
    if len(on):
        i0, i1 = on[0], on[-1]
        dt = _step(t, meta)
        sel = slice(max(0, i0 - int(0.2 / dt)), min(len(t), i1 + int(0.3 / dt)))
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
        sub = ""
        m = _metrics(d / "metrics.json")
        if m:
            keys = ["amplitude_ratio", "phase_lag_deg", "rms_error_Nm", "overshoot_Nm", "travel_rad", "settling_time_s"]
            words = {"amplitude_ratio": "amplitude ratio", "phase_lag_deg": "phase lag / deg",
                     "rms_error_Nm": "rms error / N m", "overshoot_Nm": "step overshoot / N m",
                     "travel_rad": "travel / rad", "settling_time_s": "settling time / s"}
            sub = ", ".join(f"{words[k]} {m[k]:.3g}" for k in keys if isinstance(m.get(k), (int, float)))
        fig.suptitle(f"{title}: contact torque tracking" + (f"\n{sub}" if sub else ""), fontsize=10)
        fig.tight_layout()
        p = d / "torque.png"
        _save(fig, p)
        plt.close(fig)
        out.append(p)

    lost = [_number(e.get("at")) for e in _environment(meta) if e.get("remove_contact")]
    lost = [x for x in lost if x is not None]
    if lost:
        t_l = float(lost[0])
        sel = (t >= t_l - 0.1) & (t <= t_l + 0.1)
        if np.any(sel):
            fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
            ax[0].plot(t[sel], tel["q"][sel], color="k", lw=1, label="$q$")
            ax[0].plot(t[sel], tel["q_d"][sel], color="tab:orange", lw=1.2, ls="--", label="$q_d$ set point")
            ax[0].axvline(t_l, color="0.4", ls=":", lw=0.8, label="contact removed")
            ax[0].set_ylabel("angle / rad")
            ax[0].legend(fontsize=8, loc="lower left")
            ax[1].plot(t[sel], tel["rho"][sel], color="tab:purple", lw=1.2, label=r"$\rho$ shaping")
            ax[1].step(t[sel], tel["pid_enabled"][sel], where="post", color="tab:gray", ls="--", lw=1,
                       label="PID on")
            ax[1].axvline(t_l, color="0.4", ls=":", lw=0.8)
            ax[1].set_ylim(-0.1, 1.1)
            ax[1].set_ylabel("shaping / PID on")
            ax[1].set_xlabel("time / s")
            ax[1].legend(fontsize=8, loc="lower left")
            fig.suptitle(f"{title}: contact loss, 0.1 s either side (paper Fig. 12)")
            fig.tight_layout()
            p = d / "contact-loss-zoom.png"
            _save(fig, p)
            plt.close(fig)
            out.append(p)

    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for k, (a, c) in enumerate([("F_d1", "F_t1"), ("F_d2", "F_t2")]):
        ax[k].plot(t, tel[c], label=f"$F_{{t{k + 1}}}$ from pressures", color="0.5", lw=0.6)
        ax[k].plot(t, tel[a], label=f"$F_{{d{k + 1}}}$ desired", color="tab:red", lw=1.0, ls="--", zorder=5)
        ax[k].set_ylabel("tension / N")
        ax[k].legend(fontsize=8, loc="upper right")
    ax[1].set_xlabel("time / s")
    fig.suptitle(f"{title}: cylinder tensions, desired and measured")
    fig.tight_layout()
    p = d / "forces.png"
    _save(fig, p)
    plt.close(fig)
    out.append(p)
    return out
