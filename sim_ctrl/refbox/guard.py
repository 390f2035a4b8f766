"""Admission control of the refbox: what keeps clients from flooding it.

`TokenBucket` rate-limits requests (one bucket per connection and one per
team, so more connections do not buy a team more requests). `HelloThrottle`
counts failed hellos per source address; once an address has used up its
allowance, each further hello from it waits before its key is checked, so
keys cannot be guessed quickly (a correct key still gets in, only later).
`AcceptErrors` is an event-loop exception handler that turns the traceback
asyncio logs on every failed accept (EMFILE: out of file descriptors; asyncio
itself pauses accepting for a second) into one warning per minute. Used by
`sim_ctrl.refbox.server.RefboxServer`.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import OrderedDict
from typing import Any

log = logging.getLogger(__name__)

MAX_SOURCES = 1024
"""Source addresses whose failed hellos are remembered (the oldest are forgotten)."""
ACCEPT_LOG_INTERVAL = 60.0
"""Wall seconds between two warnings about failed accepts."""


class TokenBucket:
    """`rate` tokens per second, at most `burst` saved up; one token per request."""

    __slots__ = ("burst", "rate", "stamp", "tokens")

    def __init__(self, rate: float, burst: float, now: float):
        self.rate = rate
        self.burst = burst
        self.tokens = burst
        self.stamp = now

    def _refill(self, now: float) -> None:
        elapsed, self.stamp = max(now - self.stamp, 0.0), now
        self.tokens = min(self.burst, self.tokens + elapsed * self.rate)

    def available(self, now: float) -> bool:
        self._refill(now)
        return self.tokens >= 1.0

    def take(self, now: float) -> bool:
        """Spend one token; False (nothing spent) when there is none."""
        self._refill(now)
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


class HelloThrottle:
    """Failed hellos per source address: `per_minute` are free (a bucket that
    refills at that rate); after that every hello from the address waits
    `delay` wall seconds before it is checked."""

    def __init__(self, per_minute: float, delay: float):
        self.per_minute = per_minute
        self.delay_seconds = delay
        self._buckets: OrderedDict[str, TokenBucket] = OrderedDict()
        self.delayed = 0
        """Hellos delayed so far (for the log and the tests)."""

    def failed(self, source: str, now: float) -> None:
        bucket = self._buckets.get(source)
        if bucket is None:
            bucket = TokenBucket(self.per_minute / 60.0, max(self.per_minute, 1.0), now)
            self._buckets[source] = bucket
            while len(self._buckets) > MAX_SOURCES:
                self._buckets.popitem(last=False)
        self._buckets.move_to_end(source)
        if not bucket.take(now):
            bucket.tokens = 0.0

    def delay(self, source: str, now: float) -> float:
        """Wall seconds a hello from `source` must wait now (0: none)."""
        bucket = self._buckets.get(source)
        if bucket is None or bucket.available(now):
            return 0.0
        self.delayed += 1
        return self.delay_seconds


class AcceptErrors:
    """An asyncio exception handler that reports failed accepts (out of file
    descriptors or memory) as one warning per ACCEPT_LOG_INTERVAL and hands
    everything else to the previous handler."""

    def __init__(self, loop: asyncio.AbstractEventLoop):
        self.loop = loop
        self.previous = loop.get_exception_handler()
        self.count = 0
        self._last_warning = float("-inf")

    def __call__(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        if str(context.get("message", "")).startswith("socket.accept() out of system resource"):
            self.count += 1
            now = time.monotonic()
            if now - self._last_warning >= ACCEPT_LOG_INTERVAL:
                self._last_warning = now
                log.warning(
                    "cannot accept connections (%s); retrying every second (%d failures so far)",
                    context.get("exception"),
                    self.count,
                )
            return
        if self.previous is not None:
            self.previous(loop, context)
        else:
            loop.default_exception_handler(context)

    def install(self) -> None:
        self.loop.set_exception_handler(self)

    def uninstall(self) -> None:
        self.loop.set_exception_handler(self.previous)
