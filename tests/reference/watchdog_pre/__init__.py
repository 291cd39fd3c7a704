"""FROZEN: pneuctl/runtime/watchdog.py and plausibility.py as they were at commit 574f8dc, just
before issue 13 compiled the watchdog's per-cycle check.

Used only by the parity test (tests/test_watchdog_parity.py) and scripts/bench_watchdog.py
(the reference it measures in the same run); never by the product. Do not edit: its point is
that it does not change. Only the watchdog's import of plausibility was rewritten to point here.
"""
