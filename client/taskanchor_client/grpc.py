"""The gRPC transport: `GrpcPolicyClient` over the `taskanchor.v1.PolicyService` stubs.

Needs the `grpc` extra: `pip install "taskanchor-client[grpc]"` (grpcio, protobuf and
grpcio-health-checking). This is the only module of the package that imports grpc.

Sessions act through the unary `Act` call, or with `stream=True` through `StreamAct`: one
bidirectional stream per session on which requests and replies alternate. When the stream breaks
or a reply does not come in time, the stream is cancelled, a new one opened and the same step
sent again (the server dedups it like any retry).
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

try:
    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    from taskanchor_client.proto import policy_pb2, policy_pb2_grpc
except ImportError as error:
    raise ImportError(
        f"the gRPC transport needs the grpc extra ({error}): pip install 'taskanchor-client[grpc]'"
    ) from error

from taskanchor_client.codec import array_to_tensor
from taskanchor_client.errors import (
    PolicyServerError,
    ServerNotReady,
    SessionNotFound,
    TransportError,
    error_from_grpc,
    parse_reply,
)
from taskanchor_client.retry import (
    RetryPolicy,
    call_with_retry,
    is_retryable,
    is_unsent,
    retry_policy_for,
)
from taskanchor_client.session import PolicyClient, PolicySession
from taskanchor_client.types import ActResult, Metadata, Observation, SessionInfo

SERVICE_NAME = "taskanchor.v1.PolicyService"
T = TypeVar("T")


def observation_to_proto(observation: Observation) -> policy_pb2.Observation:
    """A `taskanchor.v1.Observation` message of `observation`."""
    return policy_pb2.Observation(
        images={name: array_to_tensor(image) for name, image in observation.images.items()},
        state=array_to_tensor(observation.state),
    )


class GrpcPolicyClient(PolicyClient):
    """A policy server over gRPC.

    target: "host:port" (a "grpc://" prefix is accepted and dropped).
    api_key: sent as `authorization: Bearer <key>` metadata on every call.
    timeout: seconds per attempt; or pass `retry=RetryPolicy(...)`.
    stream: True to act through one `StreamAct` stream per session instead of unary `Act`.
    credentials: `grpc.ssl_channel_credentials(...)` for TLS; None for a plaintext channel.
    options: gRPC channel options, e.g. (("grpc.max_receive_message_length", 16 << 20),).
    """

    def __init__(
        self,
        target: str,
        *,
        api_key: str | None = None,
        timeout: float | None = None,
        retry: RetryPolicy | None = None,
        stream: bool = False,
        credentials: grpc.ChannelCredentials | None = None,
        options: Sequence[tuple[str, Any]] = (),
    ) -> None:
        self.target = target.removeprefix("grpc://")
        self.retry = retry_policy_for(timeout, retry)
        self.stream = stream
        self.call_metadata: tuple[tuple[str, str], ...] = (
            (("authorization", f"Bearer {api_key}"),) if api_key else ()
        )
        if credentials is None:
            self._channel = grpc.insecure_channel(self.target, options=list(options))
        else:
            self._channel = grpc.secure_channel(self.target, credentials, options=list(options))
        self.stub = policy_pb2_grpc.PolicyServiceStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)

    def call(self, method: Callable[..., T], request: Any, timeout_s: float) -> T:
        """One unary attempt; gRPC failures raised as the typed errors."""
        try:
            return method(request, timeout=timeout_s, metadata=self.call_metadata)
        except grpc.RpcError as error:
            raise error_from_grpc(error.code(), error.details()) from error

    def retried_call(
        self,
        method: Callable[..., T],
        request: Any,
        retry_if: Callable[[PolicyServerError], bool] = is_retryable,
    ) -> T:
        """`call` under the client's retry policy."""

        def attempt(timeout_s: float) -> T:
            return self.call(method, request, timeout_s)

        return call_with_retry(attempt, self.retry, retry_if=retry_if)[0]

    def metadata(self) -> Metadata:
        reply = self.retried_call(self.stub.GetMetadata, policy_pb2.GetMetadataRequest())
        return parse_reply(Metadata.from_proto, reply, "metadata")

    def create_session(self, instruction: str, seed: int | None = None) -> GrpcPolicySession:
        request = policy_pb2.CreateSessionRequest(instruction=instruction, seed=seed)
        reply = self.retried_call(self.stub.CreateSession, request, retry_if=is_unsent)
        info = parse_reply(SessionInfo.from_proto, reply, "create-session")
        return self._session(info)

    def get_session(self, session_id: str) -> GrpcPolicySession:
        return self._session(self.session_info(session_id))

    def session_info(self, session_id: str) -> SessionInfo:
        """`GetSession`: the session as the server sees it."""
        request = policy_pb2.GetSessionRequest(session_id=session_id)
        reply = self.retried_call(self.stub.GetSession, request)
        return parse_reply(SessionInfo.from_proto, reply, "session")

    def close_session(self, session_id: str) -> None:
        """`CloseSession`; a session that is already gone counts as closed."""
        with contextlib.suppress(SessionNotFound):
            self.retried_call(
                self.stub.CloseSession, policy_pb2.CloseSessionRequest(session_id=session_id)
            )

    def _session(self, info: SessionInfo) -> GrpcPolicySession:
        kind = GrpcStreamingSession if self.stream else GrpcPolicySession
        return kind(self, info.session_id, next_step=info.next_step)

    def _readiness(self, timeout_s: float) -> PolicyServerError | None:
        request = health_pb2.HealthCheckRequest(service=SERVICE_NAME)
        try:
            reply = self.call(self._health.Check, request, timeout_s)
        except PolicyServerError as error:
            return error
        if reply.status != health_pb2.HealthCheckResponse.SERVING:
            status = health_pb2.HealthCheckResponse.ServingStatus.Name(reply.status)
            return ServerNotReady(f"{SERVICE_NAME} health status is {status}")
        return None

    def close(self) -> None:
        self._channel.close()

    def __repr__(self) -> str:
        return f"GrpcPolicyClient({self.target!r}, stream={self.stream})"


class GrpcPolicySession(PolicySession):
    """A session acting through unary `Act` calls."""

    def __init__(self, client: GrpcPolicyClient, session_id: str, next_step: int = 0) -> None:
        super().__init__(session_id, client.retry, next_step)
        self._client = client

    def info(self) -> SessionInfo:
        return self._client.session_info(self.session_id)

    def _close_remote(self) -> None:
        self._client.close_session(self.session_id)

    def _encode_act(self, step: int, observation: Observation) -> policy_pb2.ActRequest:
        return policy_pb2.ActRequest(
            session_id=self.session_id, step=step, observation=observation_to_proto(observation)
        )

    def _send_act(self, request: policy_pb2.ActRequest, timeout_s: float) -> ActResult:
        reply = self._client.call(self._client.stub.Act, request, timeout_s)
        return parse_reply(ActResult.from_proto, reply, "act")


_END_OF_REQUESTS = object()


class _ActStream:
    """One open `StreamAct` call. A reader thread moves replies (or the error that ended the
    stream) into a queue, so that waiting for one reply can time out."""

    def __init__(self, client: GrpcPolicyClient) -> None:
        self._requests: queue.Queue[object] = queue.Queue()
        self._replies: queue.Queue[policy_pb2.ActReply | PolicyServerError] = queue.Queue()
        requests: Iterator[Any] = iter(self._requests.get, _END_OF_REQUESTS)
        self._call = client.stub.StreamAct(requests, metadata=client.call_metadata)
        self._reader = threading.Thread(target=self._read, name="StreamAct-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        try:
            for reply in self._call:
                self._replies.put(reply)
        except grpc.RpcError as error:
            self._replies.put(error_from_grpc(error.code(), error.details()))
        else:
            self._replies.put(TransportError("the server ended the act stream"))

    def exchange(self, request: policy_pb2.ActRequest, timeout_s: float) -> policy_pb2.ActReply:
        """Send one request and wait up to `timeout_s` for its reply."""
        self._requests.put(request)
        try:
            reply = self._replies.get(timeout=timeout_s)
        except queue.Empty:
            raise TransportError(f"no reply on the act stream within {timeout_s} s") from None
        if isinstance(reply, PolicyServerError):
            raise reply
        return reply

    def close(self) -> None:
        """Half-close the request side, then cancel (a no-op if the call already ended)."""
        self._requests.put(_END_OF_REQUESTS)
        self._call.cancel()


class GrpcStreamingSession(GrpcPolicySession):
    """A session acting through one `StreamAct` stream, reopened after a failure.

    The stream opens on the first `act` and closes with the session.
    """

    def __init__(self, client: GrpcPolicyClient, session_id: str, next_step: int = 0) -> None:
        super().__init__(client, session_id, next_step)
        self._stream: _ActStream | None = None

    def _send_act(self, request: policy_pb2.ActRequest, timeout_s: float) -> ActResult:
        if self._stream is None:
            self._stream = _ActStream(self._client)
        try:
            reply = self._stream.exchange(request, timeout_s)
        except PolicyServerError:
            # After any failure the stream is dead or out of step; the retry opens a new one.
            self._drop_stream()
            raise
        return parse_reply(ActResult.from_proto, reply, "act")

    def _drop_stream(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    def _close_remote(self) -> None:
        self._drop_stream()
        super()._close_remote()
