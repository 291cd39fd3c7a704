#!/usr/bin/env python3
"""The loop's compute of one clean cycle (the watchdog's judgement, the control cycle, the
command judged), in microseconds: the loop's one compiled step (pneuctl/runtime/step.py)
against the watchdog's and the cycle's compiled functions called one after the other from
Python (what a loop with two calls would pay).

Inputs: the recorded samples and set points of config/scenarios/contact-loss.yaml (the
parity test's recorded inputs, tests/data/cycle_inputs.npz), replayed in order; each kind has
its own watchdog and cycle and reports its command to its watchdog as the loop does. The two
alternate in windows of WINDOW cycles, so host noise lands on both alike; the garbage
collector is frozen and off, as in the real-time loop. The timed span is the loop's
`compute_ns`. For the real-time loop's compute against another checkout, alternating, see
scripts/bench_loop.py (`--code DIR`).

    .venv/bin/python scripts/bench_compute.py [--cycles 100000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hal.contract import ALL_VALID  # noqa: E402
from pneuctl.config import config_model  # noqa: E402
from pneuctl.control.cycle import RUN, ControlCycle  # noqa: E402
from pneuctl.runtime import step  # noqa: E402
from pneuctl.runtime.watchdog import CAUSE, WK, WROTE, Watchdog  # noqa: E402
from pneuctl.system.realtime import GcFreeze  # noqa: E402
from scripts._benchstats import report  # noqa: E402
from tests.reference import parity  # noqa: E402

WINDOW = 1000
PERIOD_NS = 400_000
KINDS = ("new", "reference")  # new: the loop's one step; reference: the two compiled calls from Python


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=100_000, help="cycles measured for each of the two")
    args = ap.parse_args()

    rec, configs = parity.load()
    cfg = config_model().model_validate(configs["contact-loss"])
    seq = [c for c in parity.calls(rec, "contact-loss") if c[0] == "step"]
    n_rec = len(seq)
    print(f"inputs: {n_rec} recorded cycles of contact-loss, {args.cycles} measured per kind, alternating in "
          f"windows of {WINDOW}")

    def make():
        wd, cycle = Watchdog.from_config(cfg), ControlCycle.from_config(cfg)
        return wd, cycle, step.compiled(wd, cycle)

    state = {name: make() for name in KINDS}
    times: dict[str, list[int]] = {name: [] for name in KINDS}
    perf = time.perf_counter_ns
    with GcFreeze(True):  # collected, frozen and off, as in the real-time loop
        for w0 in range(0, args.cycles, WINDOW):
            for name in KINDS:
                wd, cycle, one = state[name]
                judge, cstep, wmem, cmem = wd._judge, cycle._step, wd.mem, cycle.mem
                sup = cycle.sup
                tl = times[name]
                for k in range(w0, min(w0 + WINDOW, args.cycles)):
                    i = k % n_rec
                    if i == 0 and k:  # the recording over again from a fresh state
                        wd, cycle, one = state[name] = make()
                        judge, cstep, wmem, cmem, sup = wd._judge, cycle._step, wd.mem, cycle.mem, cycle.sup
                    _op, _k, (p11, p12, p21, p22, x1, x2), (q_d2, tau_d_f, k_imp, d_imp), _u, _c = seq[i]
                    now = i * PERIOD_NS
                    t = i * 4e-4
                    ev = WROTE if i else 0
                    if name == "new":
                        t0 = perf()
                        w, _tr, u1, u2 = one(wmem, cmem, ev, 0, i + 1, ALL_VALID, p11, p12, p21, p22, x1, x2, 0, now, t,
                                             q_d2, tau_d_f, k_imp, d_imp, True)
                        t1 = perf()
                    else:
                        t0 = perf()
                        w = judge(wmem, ev, 0, i + 1, ALL_VALID, p11, p12, p21, p22, x1, x2, 0, now)
                        if not w & CAUSE:
                            _tr, u1, u2 = cstep(cmem, RUN, p11, p12, p21, p22, x1, x2, t, q_d2, tau_d_f, k_imp, d_imp,
                                                sup.unified)
                            if u1 - u1 == 0.0 and u2 - u2 == 0.0:
                                wd.wk[WK.U1_NEXT], wd.wk[WK.U2_NEXT] = u1, u2  # what the one step leaves for WROTE
                        t1 = perf()
                    if w & CAUSE:
                        raise SystemExit(f"{name}: the watchdog refused recorded cycle {i}: {wd.text(w)}")
                    tl.append(t1 - t0)
    print("new: the loop's one compiled step; reference: the watchdog's judge, then the cycle's step, from Python")
    res = report(times, KINDS, "the loop's compute of a clean cycle")
    print(f"compute median: {res['new'][0]:.2f} us (two calls: {res['reference'][0]:.2f} us)")


if __name__ == "__main__":
    main()
