"""The operator server: JSON lines over the loop's Unix socket, in a process of its own.

    process.py    starting and stopping the server's process (`start`, `Running`), and the
                  process itself (`main`)
    server.py     the event loop: accept, read, dispatch, flush, close
    link.py       the link to the loop's process: shared memory and two pipes
    access.py     who may observe and who may command (the peer's credentials)
    ratelimit.py  requests per second per client
    audit.py      the audit trail in the run's events.jsonl, and the console
    status.py     what `status` answers

Why a process and not a thread of the loop's: a server thread competes with the loop for the
GIL on every request (link.py's docstring; docs/design.md, "Operator interface", has the
measurements). The clients (pneuctl.operator.client) never import this package; the loop's
`pneuctl run` imports only process.py.
"""
