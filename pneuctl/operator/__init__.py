"""The operator's side of the socket: a client (`client.py`) and the live view (`watch.py`).

Imports no part of the loop: a client finds the socket (pneuctl.runtime.opsocket) and
speaks JSON lines to it, nothing more.
"""
