"""RetryPolicy and call_with_retry on their own (no transport)."""

import pytest

from taskanchor_client import errors
from taskanchor_client.retry import RetryPolicy, call_with_retry, is_unsent, retry_policy_for


def test_backoff_doubles_up_to_the_cap():
    policy = RetryPolicy(attempts=6, base_delay_s=0.1, max_delay_s=0.5)
    assert [policy.delay_s(i) for i in range(5)] == [0.1, 0.2, 0.4, 0.5, 0.5]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"attempts": 0}, "attempts must be >= 1"),
        ({"base_delay_s": 2.0, "max_delay_s": 1.0}, "base_delay_s <= max_delay_s"),
        ({"base_delay_s": -1.0}, "base_delay_s <= max_delay_s"),
        ({"timeout_s": 0}, "timeout_s must be positive"),
    ],
)
def test_policy_validation(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RetryPolicy(**kwargs)


def test_retry_policy_for():
    assert retry_policy_for(None, None) == RetryPolicy()
    assert retry_policy_for(2.5, None).timeout_s == 2.5
    custom = RetryPolicy(attempts=2)
    assert retry_policy_for(None, custom) is custom
    with pytest.raises(ValueError, match="either"):
        retry_policy_for(1.0, custom)


def test_retries_transport_errors_with_backoff_then_succeeds():
    failures = [errors.TransportError("timeout"), errors.ServerNotReady("warming up")]
    timeouts, sleeps = [], []

    def attempt(timeout_s):
        timeouts.append(timeout_s)
        if failures:
            raise failures.pop(0)
        return "ok"

    policy = RetryPolicy(attempts=3, base_delay_s=0.01, max_delay_s=1.0, timeout_s=0.7)
    assert call_with_retry(attempt, policy, sleep=sleeps.append) == ("ok", 3)
    assert timeouts == [0.7, 0.7, 0.7]
    assert sleeps == [0.01, 0.02]


def test_exhausted_transport_retries_raise_transport_error():
    calls = []

    def attempt(timeout_s):
        calls.append(timeout_s)
        raise errors.TransportError("connection reset", connected=True)

    with pytest.raises(errors.TransportError, match="gave up after 4 attempt") as info:
        call_with_retry(attempt, RetryPolicy(attempts=4), sleep=lambda s: None)
    assert len(calls) == 4 and info.value.attempts == 4


def test_exhausted_not_ready_raises_the_servers_error():
    def attempt(timeout_s):
        raise errors.ServerNotReady("model loading", status=503)

    with pytest.raises(errors.ServerNotReady, match="model loading"):
        call_with_retry(attempt, RetryPolicy(attempts=2), sleep=lambda s: None)


@pytest.mark.parametrize(
    "error", [errors.StepConflict("x"), errors.SessionNotFound("x"), errors.BadReply("x")]
)
def test_server_answers_are_not_retried(error):
    calls = []

    def attempt(timeout_s):
        calls.append(1)
        raise error

    with pytest.raises(type(error)):
        call_with_retry(attempt, RetryPolicy(attempts=5), sleep=lambda s: None)
    assert len(calls) == 1


def test_is_unsent_retries_only_what_cannot_have_arrived():
    assert is_unsent(errors.TransportError("refused", connected=False))
    assert is_unsent(errors.ServerNotReady("warming up"))
    assert not is_unsent(errors.TransportError("read timeout", connected=True))
