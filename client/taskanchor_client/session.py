"""The one client interface over every transport: `PolicyClient` and `PolicySession`.

A `PolicySession` is one episode on the server. It numbers its act calls itself (0, 1, 2, ...),
encodes each observation once and, on a timeout, a dropped connection or `ServerNotReady`,
sends the same step with the same bytes again (bounded exponential backoff, `RetryPolicy`). The
server answers a repeated step from its stored reply (`replayed=True`), so a retry never adds a
frame to the session's memory twice. Errors the server answered with raise at once, typed
(`taskanchor_client.errors`). Transports implement `_encode_act` and `_send_act` only.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import replace
from types import TracebackType
from typing import Any, TypeVar

from taskanchor_client.errors import BadReply, PolicyServerError, TransportError
from taskanchor_client.retry import RetryPolicy, call_with_retry
from taskanchor_client.types import ActResult, Metadata, Observation, SessionInfo

_Session = TypeVar("_Session", bound="PolicySession")
_Client = TypeVar("_Client", bound="PolicyClient")


class PolicySession(ABC):
    """One episode: the server-side memory of one robot run, created with its instruction.

    Use it as a context manager to close it (free the server's memory) at the end.
    """

    def __init__(self, session_id: str, retry: RetryPolicy, next_step: int = 0) -> None:
        self._session_id = session_id
        self._retry = retry
        self._next_step = next_step
        self._closed = False
        # Steps are numbered in call order; the lock keeps that true if threads share a session.
        self._lock = threading.Lock()

    @property
    def session_id(self) -> str:
        return self._session_id

    @property
    def next_step(self) -> int:
        """The step number the next `act` call will send."""
        return self._next_step

    def act(self, observation: Observation | Mapping[str, Any]) -> ActResult:
        """Send one observation, get the action chunk.

        observation: `{"images": {camera: uint8 (H, W, 3)}, "state": (state_dim,)}` (state is
        converted to float32) or an `Observation`.
        Returns an `ActResult` with actions float32 (prediction_horizon, action_dim).
        Raises ValueError for a malformed observation (before anything is sent), the typed
        server errors, or `TransportError` once the retries are spent. A failed call does not
        advance the step counter.
        """
        start = time.perf_counter()
        checked = Observation.from_mapping(observation)
        with self._lock:
            if self._closed:
                raise RuntimeError(f"session {self._session_id} is closed; create a new one")
            step = self._next_step
            request = self._encode_act(step, checked)
            result, attempts = call_with_retry(
                lambda timeout_s: self._send_act(request, timeout_s), self._retry
            )
            latency_ms = (time.perf_counter() - start) * 1e3
            if result.step != step or result.session_id != self._session_id:
                raise BadReply(
                    f"reply for session {result.session_id} step {result.step} to a request for "
                    f"session {self._session_id} step {step}"
                )
            self._next_step = step + 1
        return replace(result, latency_ms=latency_ms, attempts=attempts)

    def close(self) -> None:
        """Close the session on the server (idempotent; a session already gone counts as closed)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._close_remote()

    @abstractmethod
    def info(self) -> SessionInfo:
        """The session as the server sees it now."""

    @abstractmethod
    def _close_remote(self) -> None:
        """Delete the session on the server, ignoring `SessionNotFound`."""

    @abstractmethod
    def _encode_act(self, step: int, observation: Observation) -> Any:
        """The transport's request for `step`, built once and sent again on every retry."""

    @abstractmethod
    def _send_act(self, request: Any, timeout_s: float) -> ActResult:
        """Send one act request; raise `PolicyServerError` subclasses on failure."""

    def __enter__(self: _Session) -> _Session:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._session_id!r}, next_step={self._next_step})"


class PolicyClient(ABC):
    """A connection to one policy server. Closing it does not close its sessions."""

    @abstractmethod
    def metadata(self) -> Metadata:
        """The model's metadata (dims, horizons, cameras, instructions)."""

    @abstractmethod
    def create_session(self, instruction: str, seed: int | None = None) -> PolicySession:
        """Start an episode. seed: the action head's sampling noise (random when None).

        Retried only when the request surely did not arrive (no connection, or the server
        answered `ServerNotReady`), since a repeat would create a second session.
        """

    @abstractmethod
    def get_session(self, session_id: str) -> PolicySession:
        """Reattach to an existing session; its step counter resumes at the server's next_step."""

    @abstractmethod
    def close(self) -> None:
        """Release the connection."""

    @abstractmethod
    def _readiness(self, timeout_s: float) -> PolicyServerError | None:
        """None when the server is ready, else the error that says why not."""

    def ready(self) -> bool:
        """Whether the model is loaded and warmed up (False also when unreachable)."""
        return self._readiness(timeout_s=5.0) is None

    def wait_until_ready(self, timeout_s: float = 60.0, poll_s: float = 0.5) -> None:
        """Block until the server is ready; raise the last reason (`ServerNotReady`,
        `TransportError`) if it is not within `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            reason = self._readiness(timeout_s=max(0.1, min(5.0, remaining)))
            if reason is None:
                return
            if time.monotonic() + poll_s > deadline:
                if isinstance(reason, TransportError):
                    raise TransportError(
                        f"server not reachable within {timeout_s} s: {reason.message}",
                        connected=reason.connected,
                    ) from reason
                raise reason
            time.sleep(poll_s)

    def __enter__(self: _Client) -> _Client:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()
