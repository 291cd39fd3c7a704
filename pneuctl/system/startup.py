"""A command's start-up without the cyclic garbage collector.

Start-up allocates some million objects that live as long as the process (pydantic's
schemas when the config models are built, numba's typing registries when the compiled code
is loaded from its cache), and the collector scans them again and again while they are made:
a measurable share of a `pneuctl sim` (scripts/bench_sim.py, alternating with the code
before; docs/design.md, "Start-up and exit"). So `pneuctl sim` and
`pneuctl run` hold the collector off (`hold`) while they start; once the session is open
(`started`, from `Session.open`), what exists is frozen (the collector never scans it again)
and the collector is back on for the run (`pneuctl run` then freezes it for the real-time
loop as before). The command line's `release`, when a command returns, ends a hold that no
session ended (a command that failed before its session opened). Only a `pneuctl` process
holds it (`process_entry`): a call of the command line from Python (tests, a notebook) would
freeze its caller's objects for good. Elsewhere nothing holds it, and `started` does nothing.
"""

from __future__ import annotations

import gc

_held = False
# set by the command line when it is the process itself (not a call of `main` from Python, as
# tests and notebooks make): only then is freezing start-up's objects for good harmless
process_entry = False


def hold() -> None:
    """Collector off until `started` or `release` (if it was on; only in a `pneuctl` process)."""
    global _held
    if process_entry and gc.isenabled():
        gc.disable()
        _held = True


def started() -> None:
    """Start-up is over: freeze what exists, collector back on (only after a `hold`)."""
    global _held
    if _held:
        _held = False
        gc.freeze()
        gc.enable()


def release() -> None:
    """The collector back on as it was, if a hold is still in place (nothing frozen)."""
    global _held
    if _held:
        _held = False
        gc.enable()
