"""Lost and late replies in the middle of a real suite episode: the client retries the same
step, the server answers it from its stored reply, and the session's memory holds exactly one
frame per replanning call.

A proxy between client and server injects the faults on chosen act steps, each on the step's
first attempt only, so the test does not depend on timing:

- "drop": the request reaches the server, the server does the step and replies, the proxy
  closes the client's connection instead of passing the reply on;
- "delay": the proxy holds the reply until the client has given up on it (its timeout), so it
  arrives too late or not at all.

The HTTP/1.1 proxy reads whole messages; the gRPC (HTTP/2) proxy reads frames, and finds the
act calls by their request message.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, BinaryIO, Literal

import numpy as np
import pytest
from google.protobuf.message import DecodeError

from taskanchor_client import ActResult, PolicySession, RetryPolicy, connect
from taskanchor_client.codec import unpackb
from taskanchor_client.proto import policy_pb2
from taskanchor_client.runtime import ExecutionProtocol
from taskanchor_sim.evaluation import run_episode
from taskanchor_sim.tasks import TASKS

Fault = Literal["drop", "delay"]
TASK, SEED = "PutBackBlock", 10_000  # 300 steps: 30 policy calls at 20/10/10, 10 at 30/30/30
FAULTS: dict[int, Fault] = {0: "drop", 2: "delay", 3: "drop"}
TIMEOUT_S = 2.0  # per attempt: long enough for a step on a busy CPU, so delays alone time out
RETRY = RetryPolicy(attempts=4, base_delay_s=0.01, max_delay_s=0.05, timeout_s=TIMEOUT_S)


@dataclass
class FaultPlan:
    """Which act steps fail, on their first attempt; counts every act request the proxy saw."""

    faults: Mapping[int, Fault]
    attempts: Counter[int] = field(default_factory=Counter)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def take(self, step: int | None) -> Fault | None:
        if step is None:  # not an act call
            return None
        with self._lock:
            self.attempts[step] += 1
            return self.faults.get(step) if self.attempts[step] == 1 else None


Relay = Callable[[socket.socket, socket.socket, FaultPlan], None]


class FaultyProxy:
    """A TCP listener on 127.0.0.1 that hands each client connection, with a fresh connection
    to the server, to `relay(client, server, plan)` in a thread of its own."""

    def __init__(self, upstream: tuple[str, int], relay: Relay, plan: FaultPlan) -> None:
        self.upstream, self.relay, self.plan = upstream, relay, plan
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self._sockets: list[socket.socket] = []
        self._threads = [threading.Thread(target=self._accept, daemon=True)]
        self._threads[0].start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self._listener.accept()
            except OSError:  # the listener was shut down
                return
            server = socket.create_connection(self.upstream)
            self._sockets += [client, server]
            thread = threading.Thread(target=self._relay_quietly, args=(client, server))
            self._threads.append(thread)
            thread.start()

    def _relay_quietly(self, client: socket.socket, server: socket.socket) -> None:
        try:
            with contextlib.suppress(OSError):  # either side may go away at any time
                self.relay(client, server, self.plan)
        finally:
            hang_up(client, server)

    def close(self) -> None:
        hang_up(self._listener, *self._sockets)  # a shutdown, unlike close, wakes accept()
        for thread in self._threads:
            thread.join(10)


def hang_up(*sockets: socket.socket) -> None:
    for sock in sockets:
        with contextlib.suppress(OSError):
            sock.shutdown(socket.SHUT_RDWR)
        sock.close()


# ---- HTTP/1.1 --------------------------------------------------------------------------------


def read_http_message(stream: BinaryIO) -> tuple[bytes, bytes] | None:
    """One HTTP/1.1 message as (head, body); None when the peer closed the connection."""
    lines = [stream.readline()]
    if not lines[0]:
        return None
    while lines[-1] not in (b"\r\n", b""):
        lines.append(stream.readline())
    length = 0
    for line in lines[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"transfer-encoding":
            raise ValueError("chunked bodies are not expected from the server or the client")
        if name.strip().lower() == b"content-length":
            length = int(value)
    return b"".join(lines), stream.read(length)


def http_act_step(head: bytes, body: bytes) -> int | None:
    method, path = head.split(b" ", 2)[:2]
    if method != b"POST" or not path.endswith(b"/act"):
        return None
    return int(unpackb(body)["step"])


def relay_http(client: socket.socket, server: socket.socket, plan: FaultPlan) -> None:
    from_client, from_server = client.makefile("rb"), server.makefile("rb")
    while (request := read_http_message(from_client)) is not None:
        fault = plan.take(http_act_step(*request))
        server.sendall(b"".join(request))
        reply = read_http_message(from_server)
        if reply is None or fault == "drop":  # the server did the step; the client never hears
            return
        if fault == "delay":
            client.recv(1)  # returns when the client, timed out, closes the connection
            return
        client.sendall(b"".join(reply))


# ---- gRPC: HTTP/2 frames ---------------------------------------------------------------------

PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n"
DATA, HEADERS, RST_STREAM = 0x0, 0x1, 0x3
END_STREAM, PADDED = 0x1, 0x8


@dataclass(frozen=True)
class Frame:
    raw: bytes
    kind: int
    flags: int
    stream: int

    @property
    def payload(self) -> bytes:
        payload = self.raw[9:]
        if self.kind == DATA and self.flags & PADDED:
            return payload[1 : len(payload) - payload[0]]
        return payload

    @property
    def ends_stream(self) -> bool:
        return self.kind in (DATA, HEADERS) and bool(self.flags & END_STREAM)


def read_exactly(sock: socket.socket, size: int) -> bytes | None:
    chunks, left = [], size
    while left:
        chunk = sock.recv(left)
        if not chunk:
            return None
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def read_frame(sock: socket.socket) -> Frame | None:
    header = read_exactly(sock, 9)
    if header is None:
        return None
    body = read_exactly(sock, int.from_bytes(header[:3], "big"))
    if body is None:
        return None
    stream = int.from_bytes(header[5:9], "big") & 0x7FFF_FFFF
    return Frame(header + body, header[3], header[4], stream)


def grpc_act_step(body: bytes) -> int | None:
    """The step of a gRPC request body (one length-prefixed message) if it is an `ActRequest`:
    other requests parse as one too, but carry no observation."""
    if len(body) < 5 or body[0] != 0:  # compressed or empty: not ours
        return None
    try:
        request = policy_pb2.ActRequest.FromString(body[5 : 5 + int.from_bytes(body[1:5], "big")])
    except DecodeError:
        return None
    return request.step if request.observation.images else None


@dataclass
class Http2Relay:
    """One relayed HTTP/2 connection. Frames pass through, but those of a faulted act call's
    reply are held back: a "drop" ends the connection once the reply is complete; a "delay"
    lets them go when the client has cancelled the call (late frames must still reach it:
    they update its header-compression state)."""

    client: socket.socket
    server: socket.socket
    plan: FaultPlan
    held: dict[int, tuple[Fault, list[Frame]]] = field(default_factory=dict)  # by stream
    lock: threading.Lock = field(default_factory=threading.Lock)

    def requests(self) -> None:
        preface = read_exactly(self.client, len(PREFACE))
        if preface != PREFACE:
            raise ValueError("not an HTTP/2 client")
        self.server.sendall(preface)
        bodies: dict[int, bytearray] = {}
        while (frame := read_frame(self.client)) is not None:
            if frame.kind == DATA:
                bodies.setdefault(frame.stream, bytearray()).extend(frame.payload)
            if frame.ends_stream:
                fault = self.plan.take(grpc_act_step(bytes(bodies.pop(frame.stream, b""))))
                if fault is not None:
                    with self.lock:  # before the request is passed on, so before its reply
                        self.held[frame.stream] = (fault, [])
            if frame.kind == RST_STREAM and frame.stream in self.held:
                with self.lock:
                    _, frames = self.held.pop(frame.stream)
                    self.client.sendall(b"".join(f.raw for f in frames))
            self.server.sendall(frame.raw)

    def replies(self) -> None:
        with contextlib.suppress(OSError):
            while (frame := read_frame(self.server)) is not None:
                with self.lock:
                    if frame.stream not in self.held:
                        self.client.sendall(frame.raw)
                        continue
                    fault, frames = self.held[frame.stream]
                    frames.append(frame)
                if fault == "drop" and frame.ends_stream:
                    break
        hang_up(self.client, self.server)


def relay_grpc(client: socket.socket, server: socket.socket, plan: FaultPlan) -> None:
    relay = Http2Relay(client, server, plan)
    threading.Thread(target=relay.replies, daemon=True).start()
    relay.requests()


# ---- the test --------------------------------------------------------------------------------


class RecordingSession:
    """A policy session whose replies the test keeps."""

    def __init__(self, session: PolicySession) -> None:
        self.session = session
        self.replies: list[ActResult] = []

    def act(self, observation: Any) -> ActResult:
        reply = self.session.act(observation)
        self.replies.append(reply)
        return reply


RELAYS: dict[str, Relay] = {"http": relay_http, "grpc": relay_grpc}


@contextlib.contextmanager
def faulty_proxy(upstream_url: str, plan: FaultPlan) -> Iterator[str]:
    """The address of a proxy to `upstream_url` that injects `plan`'s faults, same scheme."""
    scheme, _, address = upstream_url.partition("://")
    host, _, port = address.rpartition(":")
    proxy = FaultyProxy((host, int(port)), RELAYS[scheme], plan)
    try:
        yield f"{scheme}://127.0.0.1:{proxy.port}"
    finally:
        proxy.close()


def episode(url: str) -> tuple[RecordingSession, int]:
    """The suite episode through the robot-loop runtime; its replies and the memory frames
    the server's session holds at the end."""
    with connect(url, retry=RETRY) as client:
        protocol = ExecutionProtocol.from_metadata(client.metadata())
        with client.create_session(TASKS[TASK].instruction, seed=SEED) as session:
            recording = RecordingSession(session)
            outcome = run_episode(TASK, SEED, recording, protocol)
            assert len(outcome.calls) == len(recording.replies)
            return recording, session.info().memory_frames


@pytest.mark.parametrize("transport", ["http", "grpc"])
def test_lost_and_late_replies_neither_lose_nor_repeat_a_memory_frame(policy_server, transport):
    plan = FaultPlan(FAULTS)
    with faulty_proxy(policy_server.url(transport), plan) as url:
        faulty, memory_frames = episode(url)
    calls = len(faulty.replies)
    assert calls > max(FAULTS), f"the episode ended after {calls} calls, before the faults"
    assert memory_frames == calls  # one frame per replanning call: none lost, none twice
    assert [r.step for r in faulty.replies] == list(range(calls))
    for step in FAULTS:
        reply = faulty.replies[step]
        assert plan.attempts[step] >= 2  # the lost attempt reached the server...
        assert reply.attempts >= 2 and reply.replayed  # ...which did the step: the retry replayed
        assert reply.memory_frames == step + 1
    assert set(plan.attempts) == set(range(calls))  # every act went through the proxy

    # The same episode without faults: the same replies, so the memory the policy read at
    # every step was the same too.
    clean, clean_frames = episode(policy_server.url(transport))
    assert clean_frames == memory_frames
    for got, expected in zip(faulty.replies, clean.replies, strict=True):
        np.testing.assert_allclose(got.actions, expected.actions, atol=1e-5)
        assert got.coordinate == pytest.approx(expected.coordinate, abs=1e-5)
