"""Importing a package with one of its optional dependencies kept out, for start-up time.

numba imports scipy (hal/model/jit.py) and structlog imports rich
(pneuctl/recording/events.py) only for features pneuctl never uses, at a cost paid by every
command's start-up; inside `without(name)` those imports find the dependency missing and
carry on without it.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def without(name: str) -> Iterator[None]:
    """Inside the block, `import name` (and of its submodules) raises ImportError, as if it were
    not installed; unless something has imported it already, then nothing changes. It
    imports normally after the block."""
    if name in sys.modules:
        yield
        return
    sys.modules[name] = None  # type: ignore[assignment]  # makes `import name...` raise ImportError
    try:
        yield
    finally:
        if sys.modules.get(name, 0) is None:
            del sys.modules[name]
