"""Bounded exponential backoff for calls that failed in transit or hit a server still warming up.

The server makes retries safe: a repeated act step returns the stored reply (`replayed: true`)
without touching the session's memory. So an act call is retried with the same step and the same
encoded observation after a timeout, a dropped connection or `ServerNotReady`; errors the server
answered with (404, 409, 422, ...) are raised at once.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from taskanchor_client.errors import PolicyServerError, ServerNotReady, TransportError

T = TypeVar("T")


@dataclass(frozen=True)
class RetryPolicy:
    """How often and how fast a failed call is repeated.

    attempts: tries in total, the first included (1 = never retry).
    base_delay_s: wait before the first retry; each further retry doubles it...
    max_delay_s: ...up to this cap.
    timeout_s: limit of one attempt (connect, send and reply), in seconds.
    """

    attempts: int = 4
    base_delay_s: float = 0.05
    max_delay_s: float = 1.0
    timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if self.attempts < 1:
            raise ValueError(f"attempts must be >= 1 (1 = no retry), got {self.attempts}")
        if self.base_delay_s < 0 or self.max_delay_s < self.base_delay_s:
            raise ValueError(
                f"need 0 <= base_delay_s <= max_delay_s, got {self.base_delay_s} and "
                f"{self.max_delay_s}"
            )
        if self.timeout_s <= 0:
            raise ValueError(f"timeout_s must be positive, got {self.timeout_s}")

    def delay_s(self, retry: int) -> float:
        """The wait before retry number `retry` (0 = the first retry)."""
        return min(self.max_delay_s, self.base_delay_s * 2.0**retry)


def retry_policy_for(timeout: float | None, retry: RetryPolicy | None) -> RetryPolicy:
    """A client's retry policy from its `timeout=` and `retry=` arguments (at most one given):
    `retry`, else the default policy with `timeout` seconds per attempt."""
    if timeout is not None and retry is not None:
        raise ValueError("give the timeout either as timeout= or as retry=RetryPolicy(timeout_s=)")
    if retry is not None:
        return retry
    return RetryPolicy() if timeout is None else RetryPolicy(timeout_s=timeout)


def is_retryable(error: PolicyServerError) -> bool:
    """Timeouts, dropped connections and `ServerNotReady`: the default for idempotent calls."""
    return error.retryable


def is_unsent(error: PolicyServerError) -> bool:
    """Failures after which the request surely did not take effect: for calls that are not
    idempotent (creating a session), which must not be repeated after a lost reply."""
    return isinstance(error, ServerNotReady) or (
        isinstance(error, TransportError) and not error.connected
    )


def call_with_retry(
    attempt: Callable[[float], T],
    policy: RetryPolicy,
    *,
    retry_if: Callable[[PolicyServerError], bool] = is_retryable,
    sleep: Callable[[float], None] = time.sleep,
) -> tuple[T, int]:
    """Run `attempt(timeout_s)` until it returns, at most `policy.attempts` times.

    Returns (its value, the number of attempts made). `attempt` must raise `PolicyServerError`
    subclasses; those `retry_if` rejects propagate at once. When the attempts run out a
    `TransportError` (naming the attempts) or the last `ServerNotReady` is raised.
    """
    for number in range(1, policy.attempts + 1):
        try:
            return attempt(policy.timeout_s), number
        except PolicyServerError as error:
            if not retry_if(error):
                raise
            if number == policy.attempts:
                if isinstance(error, TransportError):
                    raise TransportError(
                        f"gave up after {number} attempt(s): {error.message}",
                        connected=error.connected,
                        attempts=number,
                        grpc_code=error.grpc_code,
                    ) from error
                raise
            sleep(policy.delay_s(number - 1))
    raise AssertionError("unreachable: the loop returns or raises")
