"""Retries with exponential backoff, bounded by the caller's deadline.

A refused request (queue full, server restarting) is worth repeating after a pause; a malformed one
is not. The pause doubles each time (with jitter, so many robots do not retry in lockstep) and is
never shorter than the server's Retry-After. Nothing sleeps past the deadline: a forecast that
arrives after it is of no use to a planner, so the last error is raised instead.
"""

from __future__ import annotations

import asyncio
import random
import time
from dataclasses import dataclass
from typing import Awaitable, Callable, TypeVar

from .errors import DeadlineExceeded, ForecastError

T = TypeVar("T")


@dataclass(frozen=True)
class RetryPolicy:
    """How often and how patiently to repeat a refused request."""

    max_attempts: int = 5
    initial_backoff_s: float = 0.02
    max_backoff_s: float = 1.0
    multiplier: float = 2.0
    jitter: float = 0.2  # each pause is scaled by a random factor in [1 - jitter, 1 + jitter]

    def backoff_s(self, attempt: int, retry_after_s: float | None = None) -> float:
        """The pause after failed attempt number `attempt` (1-based)."""
        base = min(self.max_backoff_s, self.initial_backoff_s * self.multiplier ** (attempt - 1))
        base *= 1.0 + self.jitter * (2.0 * random.random() - 1.0)
        return max(base, retry_after_s or 0.0)


NO_RETRY = RetryPolicy(max_attempts=1)


class Deadline:
    """An absolute point on the monotonic clock, or none."""

    def __init__(self, seconds: float | None):
        self.at = None if seconds is None else time.monotonic() + float(seconds)

    def remaining(self) -> float | None:
        return None if self.at is None else self.at - time.monotonic()

    def expired(self) -> bool:
        return self.at is not None and time.monotonic() >= self.at


def _next_pause(policy: RetryPolicy, attempt: int, error: ForecastError, deadline: Deadline) -> float | None:
    """The pause before the next attempt, or None when the error should be raised now."""
    if not error.retryable or attempt >= policy.max_attempts:
        return None
    pause = policy.backoff_s(attempt, error.retry_after_s)
    remaining = deadline.remaining()
    if remaining is not None and pause >= remaining:
        return None
    return pause


def _expired(deadline: Deadline, last: ForecastError | None) -> DeadlineExceeded:
    note = f" (last error: {last})" if last else ""
    return DeadlineExceeded("DEADLINE_EXCEEDED", f"deadline passed before an answer came{note}")


def call_with_retry(fn: Callable[[Deadline, int], T], policy: RetryPolicy, deadline: Deadline) -> T:
    """Call `fn(deadline, attempt)` until it returns, a non-retryable error, or the budget is spent."""
    attempt, last = 0, None
    while True:
        if deadline.expired():
            raise _expired(deadline, last)
        attempt += 1
        try:
            return fn(deadline, attempt)
        except ForecastError as error:
            pause = _next_pause(policy, attempt, error, deadline)
            if pause is None:
                raise
            last = error
            time.sleep(pause)


async def acall_with_retry(
    fn: Callable[[Deadline, int], Awaitable[T]], policy: RetryPolicy, deadline: Deadline
) -> T:
    """`call_with_retry` for coroutines."""
    attempt, last = 0, None
    while True:
        if deadline.expired():
            raise _expired(deadline, last)
        attempt += 1
        try:
            return await fn(deadline, attempt)
        except ForecastError as error:
            pause = _next_pause(policy, attempt, error, deadline)
            if pause is None:
                raise
            last = error
            await asyncio.sleep(pause)
