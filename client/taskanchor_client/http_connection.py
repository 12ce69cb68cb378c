"""Keep-alive HTTP/1.1 connections to one server, on the standard library's `http.client`.

A robot sends a ~55 KB observation 10 times a second; on a small box the client's own CPU per
call matters (benchmarks/results/latency.md). `http.client` costs about a quarter of a
general-purpose client's CPU per call, and the thin client needs little of what those add:
one host, bytes in and out, keep-alive, timeouts. Failures are raised as `TransportError`,
with `connected=False` when the request cannot have reached the server.
"""

from __future__ import annotations

import http.client
import select
import socket
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from urllib.parse import urlsplit

from taskanchor_client.errors import TransportError

MAX_IDLE = 4  # idle connections kept per client (one per thread that calls at once)


@dataclass(frozen=True)
class HttpRequest:
    method: str
    path: str  # from the server's root, e.g. "/v1/sessions/s-1/act"
    headers: Mapping[str, str] = field(default_factory=dict)
    body: bytes | None = None
    timeout_s: float = 10.0  # the most each blocking step (connect, send, a read) may take


@dataclass(frozen=True)
class HttpResponse:
    status: int
    content_type: str  # the media type, without parameters ("application/msgpack")
    body: bytes

    @property
    def text(self) -> str:
        return self.body.decode("utf-8", errors="replace")


Send = Callable[[HttpRequest], HttpResponse]  # what HttpPolicyClient calls; tests pass fakes


class ConnectionPool:
    """`send(request)` over reused connections to `base_url` (http:// or https://).

    Safe to call from several threads: each call takes an idle connection or opens one. A path
    in `base_url` (a server behind a proxy at "https://lab/policy") prefixes every request.
    """

    def __init__(self, base_url: str) -> None:
        parts = urlsplit(base_url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(f"not an http:// or https:// server address: {base_url!r}")
        self.base_url = base_url
        self._https = parts.scheme == "https"
        self._host = parts.hostname
        self._port = parts.port
        self._prefix = parts.path.rstrip("/")
        self._idle: list[http.client.HTTPConnection] = []
        self._lock = threading.Lock()

    def send(self, request: HttpRequest) -> HttpResponse:
        connection = self._checkout(request.timeout_s)
        where = f"{request.method} {request.path}"
        try:
            connection.request(
                request.method,
                self._prefix + request.path,
                body=request.body,
                headers=dict(request.headers),
            )
            response = connection.getresponse()
            body = response.read()
        except TimeoutError as error:
            connection.close()
            raise TransportError(
                f"{where}: no reply within {request.timeout_s} s (timeout)"
            ) from error
        except (http.client.HTTPException, OSError) as error:
            connection.close()
            raise TransportError(f"{where}: connection failed: {error!r}") from error
        if response.will_close:
            connection.close()
        else:
            self._checkin(connection)
        content_type = (response.getheader("content-type") or "").split(";")[0].strip()
        return HttpResponse(response.status, content_type, body)

    def close(self) -> None:
        with self._lock:
            idle, self._idle = self._idle, []
        for connection in idle:
            connection.close()

    def _checkout(self, timeout_s: float) -> http.client.HTTPConnection:
        """An idle connection that the server has not closed, else a newly opened one."""
        while True:
            with self._lock:
                connection = self._idle.pop() if self._idle else None
            if connection is None:
                return self._open(timeout_s)
            if _still_open(connection):
                assert connection.sock is not None
                connection.sock.settimeout(timeout_s)
                return connection
            connection.close()

    def _open(self, timeout_s: float) -> http.client.HTTPConnection:
        cls = http.client.HTTPSConnection if self._https else http.client.HTTPConnection
        connection = cls(self._host, self._port, timeout=timeout_s)
        try:
            connection.connect()
        except OSError as error:  # refused, unresolvable, or no answer in time
            connection.close()
            raise TransportError(
                f"cannot connect to {self.base_url}: {error!r}", connected=False
            ) from error
        assert connection.sock is not None
        connection.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return connection

    def _checkin(self, connection: http.client.HTTPConnection) -> None:
        with self._lock:
            if len(self._idle) < MAX_IDLE:
                self._idle.append(connection)
                return
        connection.close()


def _still_open(connection: http.client.HTTPConnection) -> bool:
    """An idle keep-alive socket is readable only once the server closed it (or broke the
    protocol): such a connection would fail the next request, so it is not reused."""
    sock = connection.sock
    if sock is None:
        return False
    readable, _, _ = select.select([sock], [], [], 0)
    return not readable
