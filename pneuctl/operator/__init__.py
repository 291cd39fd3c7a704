"""The operator interface: the clients' side, the server, and what both share.

    endpoint.py   where the socket is and who holds it (the loop claims it, a client finds it)
    client.py     a client of a running loop's socket: JSON lines with ids
    view.py       what a person sees: `status` lines, the `watch` screen
    server/       the server, in a process of its own beside the loop's

client.py and view.py import neither the server nor any part of the loop (tests/test_layout.py):
a client finds the socket and speaks JSON lines to it, nothing more.
"""
