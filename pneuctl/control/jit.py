"""How the control blocks are compiled and composed into one cycle (docs/design.md, "The cycle's
record and its one step").

Every block is written once, as plain Python on floats over an explicit state array (and
a parameter array), in its own file. `block` registers it with numba for inlining into the
one compiled cycle step (pneuctl.control.cycle) and leaves the function itself plain
Python: the block's class calls it, so a block stays readable and testable alone, and a
call from Python (the fault, reset and exit paths) never compiles or dispatches anything.

Why these options:
- no fastmath: the cycle must compute what the Python form computes, bit for bit (the
  parity test, tests/test_controller_parity.py); contraction or reassociation would change
  rounding. The model equations the force controllers share with the plant (hal.model,
  fastmath there) are inlined into the cycle at numba's IR level, so they are lowered with
  the cycle's flags, not their own.
- every block inlined (`block`: numba.extending.register_jitable with inline="always";
  `model_block`: njit with inline="always"): one compiled function per cycle, so Python pays
  numba's argument conversion once, and the blocks' state arrays are slices of one array.
- `cached` for that step, in a directory named after a hash of every source it inlines:
  numba checks only the step's own file, so an edited block would otherwise run from a
  stale cache.
- the model parameters go in as a numpy record (`model_record`), not as the ModelParams
  tuple: numba converts that 44-field tuple field by field on every call, while a record
  array is one pointer, and the shared model functions read its fields by the same names.
  The cycle's state and parameter arrays are fields of the same record, because numba
  unboxes every array argument separately.
- `entry_point`: the compiled step's own wrapper, called without the dispatcher, which
  otherwise types every argument on every call to choose an overload, a large share of a
  call as short as the cycle's. The signature is fixed by the cycle (one record, floats, a
  bool), so it is compiled (or loaded from the cache) once, explicitly.
The figures, measured with the cycle's arguments: docs/design.md, "The cycle's record and its
one step" (the call).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

# first: it imports numba without scipy (hal/imports.py) and sets the model's cache
# directory (ours is set per function)
import hal.model.jit

# isort: split
import numba
import numpy as np
from numba.extending import register_jitable

from hal.model.jit import entry_point  # noqa: F401  (one helper for hal's and the cycle's entry points)
from hal.model.params import ModelParams

F = TypeVar("F", bound=Callable[..., Any])

CONTROL_DIR = Path(__file__).resolve().parent


def cache_dir(name: str, *extra: Path) -> str:
    """The cache directory of a compiled step that inlines the control blocks, the model and
    the files `extra` (hal.model.jit.cache_dir: named after a hash of them all)."""
    return hal.model.jit.cache_dir(name, CONTROL_DIR, *extra)


CACHE_DIR = cache_dir("control")


def block(fn: F) -> F:
    """A control block: `fn` itself, plain Python; numba compiles it inline where compiled
    code calls it (the cycle step)."""
    return register_jitable(inline="always")(fn)  # type: ignore[no-any-return]


def model_block(fn: Callable[..., Any]) -> Any:
    """A block that calls the model equations it shares with the plant (hal.model, compiled
    functions themselves): compiled like them, inlined before typing; `fn.py_func` is the
    Python form. Registered as `block`, numba's inliner of typed code left SSA warnings on
    the shared equations' variables."""
    return numba.njit(inline="always")(fn)


def cached(fn: Callable[..., Any], directory: str = CACHE_DIR) -> Any:
    """The compiled cycle step, cached on disk under `directory` (CACHE_DIR: the control cycle's)."""
    return hal.model.jit.cached(fn, directory)


def model_record(P: ModelParams, ints: dict[str, int] | None = None, **arrays: int) -> np.ndarray:
    """P as a one-element structured array (fields by ModelParams' names; psi_poly a subarray),
    with a float64 subarray field of each given length after them (`model_record(P, X=40)`),
    then an int64 subarray field of each length in `ints`."""
    dt = np.dtype([(f, np.float64, (len(P.psi_poly),)) if f == "psi_poly" else (f, np.float64)
                   for f in ModelParams._fields] + [(name, np.float64, (n,)) for name, n in arrays.items()]
                  + [(name, np.int64, (n,)) for name, n in (ints or {}).items()])
    rec = np.zeros(1, dt)
    for f in ModelParams._fields:
        rec[0][f] = getattr(P, f)
    return rec
