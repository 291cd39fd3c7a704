"""The one place that decides how model equations are compiled.

Every equation is written once, in plain Python on floats, and compiled with numba so that
the SIL integrator runs them at native speed. `fn.py_func` is the same equation as plain
Python, for code that calls it a few times per cycle (numba's dispatch costs more than the
arithmetic there).

Why these options (measured on the 2-vCPU VMs, see scripts/bench_plant.py):
- `inline="always"` for the small equation functions: a non-inlined call that receives
  ModelParams (which holds the Psi table) pays an atomic reference count on the array;
  with ~40 such calls per derivative that alone halved the plant's speed.
- `jit_outer` for the few big functions (the derivative, the integrator): inlining those
  too made compilation take ~50 s instead of a few.
- fastmath without `nnan`/`ninf`: contraction and reciprocals are allowed, but NaN and
  infinity keep their meaning so the divergence check still sees them.
"""

import hashlib
import os
from pathlib import Path

import numba

# numba invalidates a cached function only when its *own* file changes, but rk4 inlines the
# equations of gas.py, valve.py, ...: after an edit there, the plant would keep integrating
# the old physics from the cache. So the cache lives in a directory named after a hash of
# every source file of the model: any edit gets a fresh cache. NUMBA_CACHE_DIR still wins.
_MODEL_DIR = Path(__file__).resolve().parent


def _model_hash() -> str:
    h = hashlib.sha256()
    for f in sorted(_MODEL_DIR.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


if not os.environ.get("NUMBA_CACHE_DIR"):
    _base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "pneuctl"
    numba.config.CACHE_DIR = str(_base / f"numba-{_model_hash()}")  # type: ignore[attr-defined]

_FASTMATH = {"contract", "arcp", "reassoc", "nsz"}


def jit(fn):
    return numba.njit(cache=True, fastmath=_FASTMATH, error_model="numpy", inline="always")(fn)


def jit_outer(fn):
    return numba.njit(cache=True, fastmath=_FASTMATH, error_model="numpy")(fn)
