"""The shaping function rho of (24)-(25), implemented with its intent
(docs/design.md, "Traps in the paper", 2).

Convention: `push` = +1 or -1 is the direction in which the torque controller pushes the
link (towards the contact); `excursion` = push * (q - q_d) is how far the link has moved past
the impedance set point q_d in that direction. Then

    rho = 1                                      excursion <= band
    rho = (1 + cos(pi (excursion - band) / width)) / 2     band < excursion < band + width
    rho = 0                                      excursion >= band + width

(band = Delta_q_s1, width = d_max). While the link rests on the contact it sits *before* the
set point (q_d = q_c - eps lies inside the object), so rho = 1; after a contact loss the link
runs past q_d and rho falls continuously to 0. The printed (25) with q* = q~ - sign(tau_d)
Delta_q_s1 gives rho ~0.4-0.6 at rest in contact, which contradicts Fig. 11/12.

Non-finite inputs (pneuctl/control/finite.py): without a position there is no excursion,
and without an excursion no reason to let the torque controller push, so rho = 0 when q,
q_d, push or band is NaN or +-inf (before this rule a NaN excursion gave a NaN rho, and -inf
gave rho = 1: full torque). The excursion x is then NaN or +-inf (they enter it linearly,
with push = +-1; finite angles only get there by overflowing, handled below), and the
branches already sort NaN and +inf to rho = 0, so only the rho = 1 branch pays one
comparison to keep -inf out. `width` is configuration, validated at load.
"""

from __future__ import annotations

import math

from pneuctl.control.finite import all_finite
from pneuctl.control.jit import block

_NEG_INF = float("-inf")


@block
def shaping(q: float, q_d: float, push: float, band: float, width: float) -> float:
    x = push * (q - q_d) - band
    if x <= 0.0:
        if x > _NEG_INF:
            return 1.0
        # -inf: a non-finite input, or finite angles whose difference overflowed (then x <= 0 holds)
        return 1.0 if all_finite(q, q_d, push, band) else 0.0
    if x < width:
        return 0.5 * (1.0 + math.cos(math.pi * x / width))
    return 0.0  # x >= width, and NaN (every comparison False) or +inf
