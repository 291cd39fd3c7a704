"""The shaping function rho of (24)-(25), implemented with its intent (DESIGN.md 4.2).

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
"""

from __future__ import annotations

import math


def shaping(q: float, q_d: float, push: float, band: float, width: float) -> float:
    x = push * (q - q_d) - band
    if x <= 0.0:
        return 1.0
    if x >= width:
        return 0.0
    return 0.5 * (1.0 + math.cos(math.pi * x / width))
