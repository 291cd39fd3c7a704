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

import numba

_FASTMATH = {"contract", "arcp", "reassoc", "nsz"}


def jit(fn):
    return numba.njit(cache=True, fastmath=_FASTMATH, error_model="numpy", inline="always")(fn)


def jit_outer(fn):
    return numba.njit(cache=True, fastmath=_FASTMATH, error_model="numpy")(fn)
