"""ModelParams as one flat float64 array, for calls from Python into compiled model code.

Numba converts a NamedTuple argument field by field on every call from Python (ModelParams'
41 fields and its 13-term Psi polynomial), which was a large share of the plant's cost per
control period and most of the watchdog's model call (docs/design.md, "Flow function and
speed"). An array argument costs one buffer lookup, and `unflatten` (inlined) rebuilds the
same tuple inside compiled code, so the equations keep their readable `P.name` form and
compute with exactly the same floats.

    pv = flatten(P)               # once, when the parameters are made
    rk4_flat(x, ..., pv, ...)     # compiled entry points take pv instead of P
"""

import numpy as np

from hal.model.gas import PSI_POLY_DEGREE
from hal.model.jit import jit
from hal.model.params import ModelParams

N_POLY = PSI_POLY_DEGREE + 1
N_FLAT = len(ModelParams._fields) - 1 + N_POLY


def flatten(P: ModelParams) -> np.ndarray:
    """The fields of P in declaration order, psi_poly expanded in place (read-only array)."""
    if len(P.psi_poly) != N_POLY:
        raise ValueError(f"psi_poly must have {N_POLY} coefficients (got {len(P.psi_poly)})")
    out: list[float] = []
    for name in ModelParams._fields:
        if name == "psi_poly":
            out.extend(float(c) for c in P.psi_poly)
        else:
            out.append(float(getattr(P, name)))
    a = np.array(out, dtype=np.float64)
    a.flags.writeable = False
    return a


# Written out rather than generated: numba caches only functions with a source file. The
# order is ModelParams' field order; tests/test_plant_api.py checks the round trip.
@jit
def unflatten(pv):
    return ModelParams(
        pv[0], pv[1], pv[2], pv[3], pv[4], pv[5], pv[6], pv[7], pv[8], pv[9], pv[10], pv[11], pv[12],
        pv[13], (pv[14], pv[15], pv[16], pv[17], pv[18], pv[19], pv[20], pv[21], pv[22], pv[23], pv[24],
                 pv[25], pv[26]), pv[27], pv[28], pv[29], pv[30], pv[31], pv[32], pv[33], pv[34], pv[35], pv[36],
        pv[37], pv[38], pv[39], pv[40], pv[41], pv[42], pv[43], pv[44], pv[45], pv[46], pv[47], pv[48],
        pv[49], pv[50], pv[51], pv[52])
