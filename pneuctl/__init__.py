"""pneuctl: real-time controller runtime for a pneumatically actuated antagonistic joint."""

__version__ = "0.1.0"
