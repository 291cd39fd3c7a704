"""A recording as MCAP, the container Foxglove and PlotJuggler open: the channels grouped in
topics (JSON messages, one per cycle, with a JSON schema whose properties carry the units),
the state by name on /state, and the events and the operator's and scenario's commands as
`foxglove.Log` messages on /events and /commands.

A message's log time is the recording's time `t` in ns (a run's clock starts at 0). NaN and
infinities, which JSON cannot hold, are written as null.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from hal.configfile import ConfigError
from pneuctl.recording.outputs import atomic
from pneuctl.recording.telemetry import Telemetry

# topics by what a person looks at together; a channel not named here goes to /other
TOPICS: dict[str, tuple[str, ...]] = {
    "/joint": ("q", "dq", "q_d", "q_d2", "q_true", "dq_true", "contact"),
    "/torque": ("tau_m", "tau_ext_hat", "tau_d_f", "tau_imp", "tau_trq", "Gamma", "tau_d", "tau_contact"),
    "/tank": ("rho", "tank_energy", "tank_power_in", "tank_power_out", "tank_limited"),
    "/impedance": ("k_imp", "d_imp", "pid_enabled"),
    "/forces": ("F_d1", "F_d2", "F_t1", "F_t2", "F_t1_true", "F_t2_true"),
    "/valves": ("u1", "u2"),
    "/pressures": ("p11", "p12", "p21", "p22"),
    "/pistons": ("xp1", "xp2"),
    "/sample": ("sample_index", "sample_t_ns", "host_ns", "lost", "valid", "status"),
    "/loop": ("compute_ns", "wake_latency_ns", "overrun", "fault", "rows_dropped"),
}
LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "critical": 5}  # foxglove.Log's levels
LOG_SCHEMA = {
    "title": "foxglove.Log", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
        "line": {"type": "integer"},
    },
}


def topics_of(tel: Telemetry) -> dict[str, list[str]]:
    """The recording's channels (t aside) by topic, in the order of TOPICS, then /other."""
    placed = {c: topic for topic, chans in TOPICS.items() for c in chans}
    out: dict[str, list[str]] = {}
    for name in tel:
        if name in ("t", "state"):
            continue
        out.setdefault(placed.get(name, "/other"), []).append(name)
    return {t: out[t] for t in [*TOPICS, "/other"] if t in out}


def _texts(a: np.ndarray) -> list[str]:
    """Each value as JSON writes it (Python's repr: the shortest text that reads back to the
    same float), null where JSON has no number (NaN, infinities). Formatting a message from
    these is several times faster than json.dumps of a dict per message."""
    if a.dtype.kind == "b":
        return ["true" if v else "false" for v in a.tolist()]
    vals = [repr(v) for v in a.tolist()]
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        for i in np.flatnonzero(~np.isfinite(a)).tolist():
            vals[i] = "null"
    return vals


def to_mcap(tel: Telemetry, events: list[dict], out: str | Path, what: str = "--mcap") -> int:
    """Write the MCAP file; returns the number of rows (cycles) it holds."""
    try:
        from mcap.writer import CompressionType, Writer
    except ImportError:
        raise ConfigError("--mcap: needs the mcap package: pip install 'pneuctl[formats]'") from None
    if "t" not in tel:
        raise ConfigError("--mcap: the recording has no time channel t (give --channels without leaving it out)")
    units = tel.units()
    desc = {c["name"]: c.get("description", "") for c in tel.meta["channels"]}
    t_ns = np.round(tel["t"] * 1e9).astype(np.int64).tolist()
    n = len(t_ns)
    with atomic(out, what) as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="pneuctl")
        w.add_metadata("pneuctl", {"config": json.dumps(tel.meta.get("config", {}), default=str),
                                   "units": json.dumps(units),
                                   "state_names": json.dumps({str(k): v for k, v in tel.state_names.items()})})
        streams = []
        for topic, chans in topics_of(tel).items():
            props = {"t": {"type": "number", "description": "s: cycle time"}}
            props.update({c: {"type": ["number", "null"], "description": f"{units.get(c, '')}: {desc.get(c, '')}"}
                          for c in chans})
            sid = w.register_schema(name=f"pneuctl{topic.replace('/', '.')}", encoding="jsonschema",
                                    data=json.dumps({"type": "object", "properties": props}).encode())
            cid = w.register_channel(topic=topic, message_encoding="json", schema_id=sid,
                                     metadata={"units": json.dumps({c: units.get(c, "") for c in chans})})
            template = "{" + ", ".join(f'"{c}": %s' for c in ("t", *chans)) + "}"
            streams.append((cid, template, [_texts(tel["t"])] + [_texts(tel[c]) for c in chans]))
        state_cid = None
        if "state" in tel:
            sid = w.register_schema(name="pneuctl.state", encoding="jsonschema", data=json.dumps(
                {"type": "object", "properties": {"t": {"type": "number"}, "state": {"type": "integer"},
                                                  "name": {"type": "string"}}}).encode())
            state_cid = w.register_channel(topic="/state", message_encoding="json", schema_id=sid)
            names = tel.state_names
            states = tel["state"].tolist()
        t_s = tel["t"].tolist()
        for i in range(n):
            ts = t_ns[i]
            for cid, template, cols in streams:
                data = (template % tuple(col[i] for col in cols)).encode()
                w.add_message(cid, log_time=ts, publish_time=ts, sequence=i, data=data)
            if state_cid is not None:
                s = int(states[i])
                w.add_message(state_cid, log_time=ts, publish_time=ts, sequence=i,
                              data=json.dumps({"t": t_s[i], "state": s, "name": names.get(s, str(s))}).encode())
        log_sid = w.register_schema(name="foxglove.Log", encoding="jsonschema", data=json.dumps(LOG_SCHEMA).encode())
        logs = {"/events": w.register_channel(topic="/events", message_encoding="json", schema_id=log_sid),
                "/commands": w.register_channel(topic="/commands", message_encoding="json", schema_id=log_sid)}
        for j, e in enumerate(events):
            t = e.get("t")
            ts = int(round(t * 1e9)) if isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) \
                else 0
            rest = {k: v for k, v in e.items() if k not in ("t", "event", "level")}
            topic = "/commands" if e.get("event") == "command" else "/events"
            text = e.get("command") if topic == "/commands" else e.get("event")
            log = {"timestamp": {"sec": ts // 1_000_000_000, "nsec": ts % 1_000_000_000},
                   "level": LEVELS.get(str(e.get("level", "info")), 2),
                   "message": f"{text}: {json.dumps(rest, default=str, sort_keys=True)}",
                   "name": str(e.get("event", "")), "file": "events.jsonl", "line": j + 1}
            w.add_message(logs[topic], log_time=ts, publish_time=ts, sequence=j, data=json.dumps(log).encode())
        w.finish()
    return n
