"""Requests per second per client process: a token bucket, and how its refusals are answered
and logged.

A client process gets `operator.rate` tokens a second, at most `operator.burst` saved up, and
each request takes one; its connections share the bucket, which outlives them (the server
keeps the last processes' buckets), so reconnecting buys no new burst. A request above the
rate is answered with one prepared line (a refusal that costs one send: nothing parsed,
nothing formatted) and counted, and the counts go into the audit trail summed, at most one
event a second per client (LOG_INTERVAL), so a flood of requests cannot become a flood of
audit lines.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

LOG_INTERVAL = 1.0  # s: rate-limit refusals are logged at most this often per client

REFUSED = (json.dumps({"id": None, "ok": False, "error": "rate limit: request refused (operator.rate)"})
           + "\n").encode()


@dataclass
class TokenBucket:
    tokens: float
    t: float  # monotonic time of the last refill
    limited: int = 0  # refusals not yet logged
    logged: float = 0.0  # monotonic time they were last logged

    def take(self, now: float, rate: float, burst: int) -> bool:
        """One token for a request at `now`; False (counted) when there is none."""
        self.tokens = min(float(burst), self.tokens + (now - self.t) * rate)
        self.t = now
        if self.tokens < 1.0:
            self.limited += 1
            return False
        self.tokens -= 1.0
        return True

    def log_due(self, now: float) -> bool:
        return bool(self.limited) and now - self.logged >= LOG_INTERVAL

    def logged_at(self, now: float) -> None:
        self.limited = 0
        self.logged = now

    def why(self, rate: float) -> str:
        """The audit line's reason for the refusals not yet logged."""
        return f"rate limit: {self.limited} requests above {rate:g}/s (operator.rate, burst)"
