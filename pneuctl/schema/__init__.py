"""The schemas of the runtime's config sections, apart from the runtime that uses them.

`watchdog.py` (the `watchdog:` section), `plausibility.py` (its sensor checks' settings and
the limits derived from them), `realtime.py` (`loop.realtime`). Pure pydantic and arithmetic:
no numba and no runtime module, so `pneuctl.config` (the root schema), `check-config` and a
client of the operator socket load a config without compiling or importing the loop.
"""
