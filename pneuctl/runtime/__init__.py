"""The real-time runtime: loop, clocks and OS real-time settings, watchdog, session, command port, `pneuctl run`."""
