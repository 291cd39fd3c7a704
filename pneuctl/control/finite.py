"""Why every block refuses a non-finite input, and how it tells one cheaply and exactly.

A NaN compares False with everything, so it slips through every limit written as a
comparison: `p > available` is False for NaN, and one NaN sample once turned the energy
tank's T into NaN and switched its limiting off for the rest of a run. So each
block checks its per-cycle inputs before it touches its state; given a NaN or +-inf it keeps
its state bit-for-bit and returns a defined safe value (each module says which and why).
A refused cycle is then exactly a skipped one: the run afterwards is the run without it.

The check, per block, is `isfinite(a + b + ...) or all_finite(a, b, ...)` (short-circuit):

- a finite sum proves every term finite: inf and NaN never come back through `+`
  (inf + finite = inf, inf + -inf = NaN, NaN + anything = NaN);
- a non-finite sum has a NaN or inf term, or finite terms that overflowed (|sum| > 1.8e308).
  Only then, on a path that normal cycles never take, `all_finite` tells the two apart, so
  the check is exact: a cycle is refused if and only if one of its inputs is NaN or +-inf.

Where a block computes anyway a few values that every input enters with a nonzero factor
(the estimator's q, F_t1, F_t2; the observer's tau_m - g + c J q_dot; the tank's power
q_dot Gamma), it sums those instead: a NaN or inf input makes one of them NaN or inf, so the
same argument holds with fewer additions. Stateless laws test their result (impedance), or
let their comparisons sort NaN and inf into branches they already have (allocation, shaping).

Of the tests measured on CPython 3.11 (5 float arguments), `isfinite` of the sum is the
cheapest: cheaper than `isfinite` per argument, than the same sum tested with `s - s != 0.0`
(a store and two loads more), and than `(a - a) + (b - b) + ...` (the figures: docs/design.md,
"Control chain", non-finite inputs). Finite but absurd values are not refused here:
judging a sensor's range is the watchdog's job. In the compiled cycle (pneuctl/control/jit.py)
the same test is compiled in.
"""

from __future__ import annotations

from math import isfinite

import hal.model.jit  # noqa: F401  (first: it imports numba without scipy, hal/imports.py)

# isort: split
from numba import literal_unroll
from numba.extending import register_jitable


# In compiled blocks this same function is compiled (a call, not inlined: numba's inliner
# takes no *args, and this runs only on the rare path). From Python it stays Python: a
# compiled dispatcher would compile per argument types on the first non-finite sample,
# inside the loop.
@register_jitable
def all_finite(*values: float) -> bool:
    """True when no value is NaN or +-inf (the exact test behind the blocks' fast sum check)."""
    for v in literal_unroll(values):  # mixed ints and floats: numba iterates those only unrolled
        if not isfinite(v):
            return False
    return True

