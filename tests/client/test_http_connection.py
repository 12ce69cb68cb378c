"""ConnectionPool, the thin client's HTTP/1.1 on the standard library, against real sockets."""

from __future__ import annotations

import http.server
import socket
import threading
import time
from collections.abc import Iterator
from typing import ClassVar

import pytest

from taskanchor_client.errors import TransportError
from taskanchor_client.http_connection import ConnectionPool, HttpRequest


class _Handler(http.server.BaseHTTPRequestHandler):
    """Echoes the path and body length; "/slow" answers late, "/drop" hangs up mid-reply."""

    protocol_version = "HTTP/1.1"
    peers: ClassVar[list[tuple[str, int]]] = []

    def do_POST(self) -> None:
        self.peers.append(self.client_address)
        body = self.rfile.read(int(self.headers["content-length"]))
        if self.path.endswith("/slow"):
            time.sleep(0.8)
        if self.path.endswith("/drop"):
            self.wfile.write(b"HTTP/1.1 200 OK\r\ncontent-length: 100\r\n\r\nshort")
            self.close_connection = True
            return
        reply = f"{self.path} {len(body)}".encode()
        self.send_response(200)
        self.send_header("content-type", "text/plain; charset=utf-8")
        self.send_header("content-length", str(len(reply)))
        if self.path.endswith("/close"):
            self.send_header("connection", "close")
        self.end_headers()
        self.wfile.write(reply)

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def server() -> Iterator[str]:
    _Handler.peers = []
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Handler)
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}"
    finally:
        httpd.shutdown()
        httpd.server_close()


def _post(pool: ConnectionPool, path: str, timeout_s: float = 2.0):
    return pool.send(HttpRequest("POST", path, {"Content-Type": "a/b"}, b"x" * 55_000, timeout_s))


def test_requests_reuse_one_keep_alive_connection(server):
    pool = ConnectionPool(server)
    replies = [_post(pool, "/v1/act") for _ in range(3)]
    assert [r.status for r in replies] == [200] * 3
    assert replies[0].text == "/v1/act 55000" and replies[0].content_type == "text/plain"
    assert len(set(_Handler.peers)) == 1
    pool.close()


def test_a_path_in_the_base_url_prefixes_every_request(server):
    assert _post(ConnectionPool(server + "/policy/"), "/v1/act").text == "/policy/v1/act 55000"


def test_a_connection_the_server_closed_is_not_reused(server):
    pool = ConnectionPool(server)
    assert _post(pool, "/close").status == 200  # "connection: close" in the reply
    assert _post(pool, "/v1/act").status == 200
    assert len(set(_Handler.peers)) == 2


def test_an_idle_connection_closed_by_the_server_is_replaced():
    """A server that hangs up on idle keep-alive connections (as uvicorn does after 5 s)."""
    listener = socket.create_server(("127.0.0.1", 0))
    accepted: list[socket.socket] = []
    hung_up = threading.Event()

    def serve() -> None:
        for _ in range(2):
            conn, _ = listener.accept()
            accepted.append(conn)
            conn.recv(65536)
            conn.sendall(b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\nok")
            conn.close()  # no "connection: close" header: the client learns it only later
            hung_up.set()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    pool = ConnectionPool(f"http://127.0.0.1:{listener.getsockname()[1]}")
    try:
        first = pool.send(HttpRequest("GET", "/readyz"))
        assert hung_up.wait(5)
        time.sleep(0.05)  # the FIN crosses the loopback
        second = pool.send(HttpRequest("GET", "/readyz"))
    finally:
        thread.join(timeout=5)
        listener.close()
    assert first.body == second.body == b"ok" and len(accepted) == 2


def test_a_refused_connection_was_never_sent():
    with socket.create_server(("127.0.0.1", 0)) as probe:
        port = probe.getsockname()[1]  # closed when the block ends: nothing listens there
    with pytest.raises(TransportError, match="cannot connect") as info:
        _post(ConnectionPool(f"http://127.0.0.1:{port}"), "/v1/act")
    assert not info.value.connected and info.value.retryable


def test_a_reply_later_than_the_timeout_is_a_transport_error(server):
    pool = ConnectionPool(server)
    with pytest.raises(TransportError, match=r"no reply within 0\.3 s") as info:
        _post(pool, "/slow", timeout_s=0.3)
    assert info.value.connected  # it was sent: only idempotent calls may be repeated
    assert _post(pool, "/v1/act").status == 200  # the timed-out connection is not reused


def test_a_reply_cut_short_is_a_transport_error(server):
    with pytest.raises(TransportError, match="connection failed") as info:
        _post(ConnectionPool(server), "/drop")
    assert info.value.connected


def test_connections_are_not_shared_between_threads_at_once(server):
    pool = ConnectionPool(server)
    results: list[int] = []

    def worker() -> None:
        results.extend(_post(pool, "/v1/act").status for _ in range(5))

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert results == [200] * 20


@pytest.mark.parametrize("url", ["grpc://host:50051", "localhost:8000", "http://"])
def test_an_address_that_is_not_http_is_refused(url):
    with pytest.raises(ValueError, match="not an http"):
        ConnectionPool(url)
