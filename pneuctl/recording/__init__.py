"""Recordings: the crash-safe telemetry format, the event log, export to CSV and MATLAB."""
