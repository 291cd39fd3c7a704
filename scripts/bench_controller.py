#!/usr/bin/env python3
"""Cost of one control cycle (sample in -> valve voltages out, every block), in microseconds.

Inputs are recorded: the calls the loop made on the cycle in config/scenarios/contact-loss.yaml
(tracking, contact, torque control, contact loss, hold, realign), as stored for the parity
test (tests/data/cycle_inputs.npz), replayed sample by sample with their set points.

Reference, measured in the same run: the cycle as it was before it was compiled (commit
ab08b21), kept frozen as the parity reference (tests/reference/control_pre13). The two
alternate in windows of WINDOW cycles, each replaying the same stretch of the recording from
its own state, so host noise (the other sessions on this machine, frequency changes) lands on
both alike. The garbage collector is frozen and off, as in the real-time loop.

    .venv/bin/python scripts/bench_controller.py [--cycles 100000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hal.contract import SensorSample  # noqa: E402
from pneuctl.config import config_model  # noqa: E402
from pneuctl.control.cycle import ControlCycle, safe_command_of  # noqa: E402
from pneuctl.system.realtime import GcFreeze  # noqa: E402
from scripts._benchstats import report  # noqa: E402
from tests.reference import parity  # noqa: E402
from tests.reference.control_pre13.cycle import ControlCycle as ReferenceCycle  # noqa: E402

WINDOW = 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=100_000, help="cycles measured for each of the two")
    args = ap.parse_args()

    rec, configs = parity.load()
    cfg = config_model().model_validate(configs["contact-loss"])
    seq = [c for c in parity.calls(rec, "contact-loss") if c[0] == "step"]
    samples = []
    for _op, k, sv, _spv, _u, _c in seq:
        samples.append(SensorSample(index=k, t_ns=k * 400_000, p11=sv[0], p12=sv[1], p21=sv[2], p22=sv[3],
                                    x1=sv[4], x2=sv[5]))
    sps = [c[3] for c in seq]
    n_rec = len(seq)
    print(f"inputs: {n_rec} recorded cycles of contact-loss, {args.cycles} measured per cycle kind, "
          f"alternating in windows of {WINDOW}")

    def make(cls):
        return cls(cfg.controller_model, cfg.controller, cfg.supervisor, cfg.loop.period, safe_command_of(cfg.plant))

    kinds = {"new": ControlCycle, "reference": ReferenceCycle}
    cycles = {name: make(cls) for name, cls in kinds.items()}
    times: dict[str, list[int]] = {name: [] for name in kinds}
    make(ControlCycle).step(samples[0], 0)  # compiled (or loaded from its cache) before measuring
    perf = time.perf_counter_ns
    with GcFreeze(True):  # collected, frozen and off, as in the real-time loop
        for w0 in range(0, args.cycles, WINDOW):
            for name, cls in kinds.items():
                cycle = cycles[name]
                sp = cycle.setpoints
                tl = times[name]
                for k in range(w0, min(w0 + WINDOW, args.cycles)):
                    i = k % n_rec
                    if i == 0 and k:
                        cycle = cycles[name] = make(cls)  # the recording over again from its first state
                        sp = cycle.setpoints
                    sp.q_d2, sp.tau_d_f, sp.stiffness, sp.damping = sps[i]
                    s = samples[i]
                    t0 = perf()
                    cycle.step(s, i)
                    tl.append(perf() - t0)
    res = report(times, kinds, "targets: median <= 3 us, p99.9 <= 30 us")
    new = res["new"]
    print(f"controller median: {new[0]:.2f} us, p99.9: {new[2]:.2f} us")


if __name__ == "__main__":
    main()
