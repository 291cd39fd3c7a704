"""The one place that decides how model equations are compiled.

Every equation is written once, in plain Python on floats, and compiled with numba so that
the SIL integrator runs them at native speed. `fn.py_func` is the same equation as plain
Python, for code that calls it a few times per cycle (numba's dispatch costs more than the
arithmetic there).

Why these options (measured with scripts/bench_plant.py; the figures are in
docs/design.md, "Flow function and speed"):
- `inline="always"` for the small equation functions: a non-inlined call that receives
  ModelParams (which holds the Psi table) pays an atomic reference count on the array, and
  with ~40 such calls per derivative that alone cost a large share of the plant's speed.
- `jit_outer` for the few big functions (the derivative, the integrator): inlining those
  too made compilation take many times longer.
- fastmath without `nnan`/`ninf`: contraction and reciprocals are allowed, but NaN and
  infinity keep their meaning so the divergence check still sees them.
"""

import hashlib
import os
import sys
from pathlib import Path
from typing import Any, Callable

from hal.imports import without


def _import_numba_without_scipy() -> None:
    """Import numba without letting it import scipy, when nothing has imported scipy yet.

    numba imports scipy for a version check, and its array maths module imports scipy.linalg
    to see whether BLAS is there for np.dot & co., which no model equation uses: a large
    share of every command's start-up, measured with `-X importtime` and
    scripts/bench_sim.py (docs/design.md, "Start-up and exit"). With scipy blocked
    during these imports numba treats it as absent (np.dot in compiled code would then
    fail to compile; no compiled code here uses it), and afterwards scipy imports
    normally for those who need it (`pneuctl export --mat`).
    """
    if "numba.np.arraymath" in sys.modules:
        return
    with without("scipy"):
        import numba
        import numba.np.arraymath  # noqa: F401  (numba loads it at the first compile or cache load)


_import_numba_without_scipy()

import numba  # noqa: E402

# numba invalidates a cached function only when its *own* file changes, but rk4 inlines the
# equations of gas.py, valve.py, ...: after an edit there, the plant would keep integrating
# the old physics from the cache. So every cache lives in a directory named after a hash of
# every source file the cached code is built from (`cache_dir`): any edit gets a fresh cache.
# NUMBA_CACHE_DIR still wins. The model's own functions use the model's directory; code built
# on the model elsewhere (the sil driver's read, the control cycle, the watchdog) names its own
# files too (`cached`).
MODEL_DIR = Path(__file__).resolve().parent
_BASE = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "pneuctl"


def source_hash(*paths: Path) -> str:
    """A hash of the given files and of every .py file in the given directories."""
    h = hashlib.sha256()
    files: list[Path] = []
    for p in paths:
        files += sorted(p.glob("*.py")) if p.is_dir() else [p]
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def cache_dir(name: str, *paths: Path) -> str:
    """The cache directory of compiled code named `name` that is built from the model and from
    `paths` (files, or directories of them): NUMBA_CACHE_DIR if set, else one named after a
    hash of them all."""
    return os.environ.get("NUMBA_CACHE_DIR") or str(_BASE / f"{name}-{source_hash(MODEL_DIR, *paths)}")


def cached(fn: Any, directory: str, **options: Any) -> Any:
    """`numba.njit(cache=True, **options)(fn)`, cached under `directory` (numba resolves the
    cache directory when the dispatcher is made: it is set just for this one)."""
    saved = numba.config.CACHE_DIR  # type: ignore[attr-defined]
    numba.config.CACHE_DIR = directory  # type: ignore[attr-defined]
    try:
        return numba.njit(cache=True, **options)(fn)
    finally:
        numba.config.CACHE_DIR = saved  # type: ignore[attr-defined]


numba.config.CACHE_DIR = cache_dir("numba")  # type: ignore[attr-defined]

_FASTMATH = {"contract", "arcp", "reassoc", "nsz"}


def jit(fn):
    return numba.njit(cache=True, fastmath=_FASTMATH, error_model="numpy", inline="always")(fn)


def jit_outer(fn):
    return numba.njit(cache=True, fastmath=_FASTMATH, error_model="numpy")(fn)


def jitable(fn: Any) -> Any:
    """`fn` itself, plain Python, that numba compiles inline where compiled code calls it
    (numba.extending.register_jitable): one implementation for a Python and a compiled path."""
    from numba.extending import register_jitable
    return register_jitable(inline="always")(fn)


def jit_exact(*sources: str) -> Callable[[Any], Any]:
    """Decorator for a compiled entry point outside hal/model that calls the model (e.g. the
    sil driver's read): no fastmath, so its own arithmetic rounds exactly as its Python form
    would (a contraction into fma changes last bits); the model functions it calls keep
    theirs. Cached under the model's files and `sources` (the files whose functions it
    inlines)."""
    def deco(fn: Any) -> Any:
        return cached(fn, cache_dir("numba", *(Path(f).resolve() for f in sources)), error_model="numpy")
    return deco


def entry_point(dispatcher: Any, *args: Any) -> Callable[..., Any]:
    """The compiled function of `dispatcher` for the types of `args` (compiled now, or loaded
    from its cache), callable without numba's per-call type dispatch. Only for arguments of
    exactly these types: nothing checks them on the way in."""
    sig = tuple(numba.typeof(a) for a in args)
    dispatcher.compile(sig)
    return dispatcher.overloads[sig].entry_point  # type: ignore[no-any-return]
