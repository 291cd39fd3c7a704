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
import sys
from pathlib import Path


def _import_numba_without_scipy() -> None:
    """Import numba without letting it import scipy, when nothing has imported scipy yet.

    numba imports scipy for a version check, and its array maths module imports
    scipy.linalg to see whether BLAS is there for np.dot & co., which no model equation
    uses: measured 90-180 ms of every command's start-up (scripts/bench_sim.py,
    `-X importtime`). With scipy blocked during these imports numba treats it as absent
    (np.dot in compiled code would then fail to compile; no compiled code here uses it),
    and afterwards scipy imports normally for those who need it (`pneuctl export --mat`).
    """
    if "scipy" in sys.modules or "numba.np.arraymath" in sys.modules:
        import numba  # noqa: F401
        return
    sys.modules["scipy"] = None  # type: ignore[assignment]  # makes `import scipy...` raise ImportError
    try:
        import numba
        import numba.np.arraymath  # noqa: F401  (numba loads it at the first compile or cache load)
    finally:
        if sys.modules.get("scipy", 0) is None:
            del sys.modules["scipy"]


_import_numba_without_scipy()

import numba  # noqa: E402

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
