"""The HTTP transport: `HttpPolicyClient` (synchronous, keep-alive), msgpack or JSON bodies.

Endpoints (docs/protocol.md): `POST /v1/sessions`, `GET|DELETE /v1/sessions/{id}`,
`POST /v1/sessions/{id}/act`, `GET /v1/metadata`, `GET /healthz`, `GET /readyz`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any, Literal
from urllib.parse import quote

from taskanchor_client.codec import json_dumps, json_loads, packb, unpackb
from taskanchor_client.errors import (
    PolicyServerError,
    SessionNotFound,
    error_from_http,
    parse_reply,
)
from taskanchor_client.http_connection import ConnectionPool, HttpRequest, HttpResponse, Send
from taskanchor_client.retry import (
    RetryPolicy,
    call_with_retry,
    is_retryable,
    is_unsent,
    retry_policy_for,
)
from taskanchor_client.session import PolicyClient, PolicySession
from taskanchor_client.types import ActResult, Metadata, Observation, SessionInfo

Encoding = Literal["msgpack", "json"]
_CONTENT_TYPES: dict[str, str] = {"msgpack": "application/msgpack", "json": "application/json"}


def _decode(response: HttpResponse) -> Any:
    """The body by its content type: msgpack, JSON, None when empty, else the text."""
    if not response.body:
        return None
    if response.content_type == _CONTENT_TYPES["msgpack"]:
        return unpackb(response.body)
    if response.content_type == _CONTENT_TYPES["json"]:
        return json_loads(response.body)
    return response.text


def _session_path(session_id: str) -> str:
    return f"/v1/sessions/{quote(session_id, safe='')}"


class HttpPolicyClient(PolicyClient):
    """A policy server over HTTP.

    base_url: e.g. "http://localhost:8000".
    api_key: sent as `Authorization: Bearer <key>` (not to /healthz and /readyz).
    encoding: "msgpack" (raw array bytes, the default) or "json" (nested lists).
    timeout: seconds per attempt; or pass `retry=RetryPolicy(...)` for the whole retry policy.
    send: a function `HttpRequest -> HttpResponse` to use instead of the network (tests pass a
    fake server); by default keep-alive connections (`http_connection.ConnectionPool`).
    """

    def __init__(
        self,
        base_url: str,
        *,
        api_key: str | None = None,
        encoding: Encoding = "msgpack",
        timeout: float | None = None,
        retry: RetryPolicy | None = None,
        send: Send | None = None,
    ) -> None:
        if encoding not in _CONTENT_TYPES:
            raise ValueError(f"encoding must be 'msgpack' or 'json', got {encoding!r}")
        self.base_url = base_url.rstrip("/")
        self.encoding: Encoding = encoding
        self.retry = retry_policy_for(timeout, retry)
        self._auth = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self._pool: ConnectionPool | None = None
        if send is None:
            self._pool = ConnectionPool(self.base_url)
            send = self._pool.send
        self._send = send

    def encode(self, body: object) -> bytes:
        """A request body in the client's encoding."""
        return packb(body) if self.encoding == "msgpack" else json_dumps(body)

    def request(
        self,
        method: str,
        path: str,
        *,
        content: bytes | None = None,
        timeout_s: float,
        authorize: bool = True,
    ) -> Any:
        """One HTTP attempt: the decoded reply body, or the typed error (never retried here)."""
        media = _CONTENT_TYPES[self.encoding]
        headers = {"Accept": media, **(self._auth if authorize else {})}
        if content is not None:
            headers["Content-Type"] = media
        response = self._send(HttpRequest(method, path, headers, content, timeout_s))
        if response.status >= 400:
            try:
                body = _decode(response)
            except ValueError:
                body = response.text
            raise error_from_http(response.status, body)
        return parse_reply(_decode, response, f"{method} {path}")

    def retried_request(
        self,
        method: str,
        path: str,
        *,
        content: bytes | None = None,
        retry_if: Callable[[PolicyServerError], bool] = is_retryable,
    ) -> Any:
        """`request` under the client's retry policy."""

        def attempt(timeout_s: float) -> Any:
            return self.request(method, path, content=content, timeout_s=timeout_s)

        return call_with_retry(attempt, self.retry, retry_if=retry_if)[0]

    def metadata(self) -> Metadata:
        return parse_reply(
            Metadata.from_http, self.retried_request("GET", "/v1/metadata"), "metadata"
        )

    def create_session(self, instruction: str, seed: int | None = None) -> HttpPolicySession:
        body: dict[str, Any] = {"instruction": instruction}
        if seed is not None:
            body["seed"] = seed
        reply = self.retried_request(
            "POST", "/v1/sessions", content=self.encode(body), retry_if=is_unsent
        )
        info = parse_reply(SessionInfo.from_http, reply, "create-session")
        return HttpPolicySession(self, info.session_id, next_step=info.next_step)

    def get_session(self, session_id: str) -> HttpPolicySession:
        info = self.session_info(session_id)
        return HttpPolicySession(self, info.session_id, next_step=info.next_step)

    def session_info(self, session_id: str) -> SessionInfo:
        """`GET /v1/sessions/{id}`: the session as the server sees it."""
        reply = self.retried_request("GET", _session_path(session_id))
        return parse_reply(SessionInfo.from_http, reply, "session")

    def close_session(self, session_id: str) -> None:
        """`DELETE /v1/sessions/{id}`; a session that is already gone counts as closed."""
        with contextlib.suppress(SessionNotFound):
            self.retried_request("DELETE", _session_path(session_id))

    def healthy(self) -> bool:
        """Whether the server process answers `GET /healthz`."""
        try:
            self.request("GET", "/healthz", timeout_s=self.retry.timeout_s, authorize=False)
        except PolicyServerError:
            return False
        return True

    def _readiness(self, timeout_s: float) -> PolicyServerError | None:
        try:
            self.request("GET", "/readyz", timeout_s=timeout_s, authorize=False)
        except PolicyServerError as error:
            return error
        return None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()

    def __repr__(self) -> str:
        return f"HttpPolicyClient({self.base_url!r}, encoding={self.encoding!r})"


class HttpPolicySession(PolicySession):
    """A session over HTTP; get one from `HttpPolicyClient.create_session` or `get_session`."""

    def __init__(self, client: HttpPolicyClient, session_id: str, next_step: int = 0) -> None:
        super().__init__(session_id, client.retry, next_step)
        self._client = client
        self._act_path = f"{_session_path(session_id)}/act"

    def info(self) -> SessionInfo:
        return self._client.session_info(self.session_id)

    def _close_remote(self) -> None:
        self._client.close_session(self.session_id)

    def _encode_act(self, step: int, observation: Observation) -> bytes:
        return self._client.encode({"step": step, "observation": observation.to_wire()})

    def _send_act(self, request: bytes, timeout_s: float) -> ActResult:
        reply = self._client.request("POST", self._act_path, content=request, timeout_s=timeout_s)
        return parse_reply(ActResult.from_http, reply, "act")
