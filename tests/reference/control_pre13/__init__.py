"""FROZEN: pneuctl/control as it was at commit ab08b21, just before issue 13 compiled the cycle.

Used only by the parity test (tests/test_controller_parity.py) and scripts/bench_controller.py
(the reference it measures in the same run); never by the product. Do not edit: its point is
that it does not change. Only its imports were rewritten to point here (and limits.py, which
is not part of the cycle, left out).
"""
