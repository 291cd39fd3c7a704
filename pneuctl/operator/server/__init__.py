"""The operator server: a process of its own beside the loop's, serving the loop's Unix socket.

    process.py    the server, starting and stopping its process (`start`, `Running`, `main`)
    link.py       the link to the loop's process: shared memory and two pipes

Why a process and not a thread of the loop's: link.py's docstring, and docs/design.md,
"Operator interface", with the measurements. The clients (pneuctl.operator.client) never
import this package; of it, `pneuctl run` imports process.py only.
"""
