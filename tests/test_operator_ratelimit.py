"""The operator server's rate limit on its own (pneuctl/operator/server/ratelimit.py): a burst,
then `rate` a second; refusals counted and logged at most once per LOG_INTERVAL."""

from __future__ import annotations

import json

from pneuctl.operator.server.ratelimit import LOG_INTERVAL, REFUSED, TokenBucket


def test_a_burst_then_the_rate():
    b = TokenBucket(tokens=5.0, t=0.0)
    assert [b.take(0.0, rate=50.0, burst=5) for _ in range(6)] == [True] * 5 + [False]
    assert b.limited == 1
    assert not b.take(0.01, rate=50.0, burst=5)  # half a token
    assert b.take(0.02, rate=50.0, burst=5)  # 1/50 s after the burst: one more
    assert [b.take(100.0, rate=50.0, burst=5) for _ in range(6)] == [True] * 5 + [False]  # never above burst


def test_refusals_are_logged_summed_and_at_most_once_an_interval():
    b = TokenBucket(tokens=0.0, t=100.0)  # monotonic times: the first refusals are due at once
    assert not b.log_due(100.0)
    for _ in range(3):
        b.take(100.0, rate=1.0, burst=1)
    assert b.log_due(100.0) and b.why(1.0) == "rate limit: 3 requests above 1/s (operator.rate, burst)"
    b.logged_at(100.0)
    assert b.limited == 0
    b.take(100.1, rate=1.0, burst=1)
    assert not b.log_due(100.1) and b.log_due(100.0 + LOG_INTERVAL)


def test_the_refusal_is_one_json_line():
    assert REFUSED.endswith(b"\n") and REFUSED.count(b"\n") == 1
    assert json.loads(REFUSED) == {"id": None, "ok": False, "error": "rate limit: request refused (operator.rate)"}
