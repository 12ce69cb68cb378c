"""The gRPC frontend: `taskanchor.v1.PolicyService` (proto/taskanchor/v1/policy.proto) and the
standard `grpc.health.v1.Health` service, on a `grpc.aio` server in the event loop.

Every handler goes through `_abort_with`: a service error becomes its status code and message; any
other exception is logged here with its traceback and becomes INTERNAL with a short message.
Requests are parsed by a lenient deserializer, so bytes that are not the method's message reach
the handler as `MalformedMessage` and are refused with INVALID_ARGUMENT, not gRPC's UNKNOWN.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import Any, NoReturn, TypeVar

import grpc
from google.protobuf.message import DecodeError
from grpc_health.v1 import health, health_pb2, health_pb2_grpc

from taskanchor.policy import PolicyMetadata
from taskanchor.serving.auth import ApiKeys, Caller
from taskanchor.serving.errors import BadRequest, InvalidObservation, ServiceError
from taskanchor.serving.metrics import CLIENT_CLOSED
from taskanchor.serving.service import PolicyService, RequestTiming
from taskanchor.serving.sessions import Session, StepReply
from taskanchor_client.codec import array_from_tensor, array_to_tensor
from taskanchor_client.proto import policy_pb2, policy_pb2_grpc

log = logging.getLogger(__name__)

SERVICE_NAME = policy_pb2.DESCRIPTOR.services_by_name["PolicyService"].full_name
Request = TypeVar("Request")
Reply = TypeVar("Reply")


# ---- messages ---------------------------------------------------------------------------------


def metadata_to_proto(metadata: PolicyMetadata) -> policy_pb2.Metadata:
    return policy_pb2.Metadata(
        model_name=metadata.model_name,
        model_version=metadata.model_version,
        variant=metadata.variant,
        trained=metadata.trained,
        description=metadata.description,
        action_dim=metadata.action_dim,
        state_dim=metadata.state_dim,
        prediction_horizon=metadata.prediction_horizon,
        execution_horizon=metadata.execution_horizon,
        replanning_horizon=metadata.replanning_horizon,
        cameras=[
            policy_pb2.Camera(name=c.name, height=c.height, width=c.width) for c in metadata.cameras
        ],
        instructions=list(metadata.instructions),
        protocol_version=metadata.protocol_version,
        policies=[
            policy_pb2.PolicyEntry(
                name=p.name,
                variant=p.variant,
                trained=p.trained,
                description=p.description,
                instructions=list(p.instructions),
            )
            for p in metadata.policies
        ],
    )


def session_to_proto(session: Session) -> policy_pb2.Session:
    return policy_pb2.Session(
        session_id=session.session_id,
        instruction=session.instruction,
        next_step=session.next_step,
        memory_frames=session.memory_frames,
        last_coordinate=session.last_coordinate,
        created_at=session.created_at,
        last_used_at=session.last_used_at,
        seed=session.seed,
    )


def reply_to_proto(reply: StepReply) -> policy_pb2.ActReply:
    return policy_pb2.ActReply(
        session_id=reply.session_id,
        step=reply.step,
        actions=array_to_tensor(reply.actions),
        coordinate=reply.coordinate,
        memory_frames=reply.memory_frames,
        timing_ms=dict(reply.timing_ms),
        replayed=reply.replayed,
    )


def observation_from_proto(request: policy_pb2.ActRequest) -> dict[str, Any]:
    """The service's `{"images", "state"}` of an ActRequest, arrays decoded strictly."""
    if not request.HasField("observation"):
        raise InvalidObservation("the ActRequest has no observation; it needs images and state")
    observation = request.observation
    if not observation.HasField("state"):
        raise InvalidObservation("the observation has no state tensor")
    return {
        "images": {
            name: _array(tensor, f"image {name!r}") for name, tensor in observation.images.items()
        },
        "state": _array(observation.state, "state"),
    }


def _array(tensor: policy_pb2.Tensor, what: str) -> Any:
    try:
        return array_from_tensor(tensor)
    except ValueError as error:
        raise InvalidObservation(f"{what}: {error}") from None


@dataclass(frozen=True)
class MalformedMessage:
    """What a handler gets for request bytes that do not parse as its message."""

    message_type: str
    error: str

    def refusal(self) -> BadRequest:
        return BadRequest(
            f"the request is not a valid {self.message_type} protobuf message ({self.error}); "
            "send it as the client's generated stubs serialise it"
        )


def _lenient(message_type: Any) -> Callable[[bytes], Any]:
    """A request deserializer that hands over malformed bytes as `MalformedMessage`."""

    def deserialize(data: bytes) -> Any:
        try:
            return message_type.FromString(data)
        except DecodeError as error:
            return MalformedMessage(message_type.DESCRIPTOR.name, str(error) or "unparsable")

    return deserialize


def _well_formed(request: Any) -> Any:
    if isinstance(request, MalformedMessage):
        raise request.refusal()
    return request


def method_handlers(servicer: PolicyServicer) -> dict[str, grpc.RpcMethodHandler]:
    """The generated stubs' handlers of every method of the service, with `_lenient` parsing."""
    service = policy_pb2.DESCRIPTOR.services_by_name["PolicyService"]
    handlers = {}
    for method in service.methods:
        streaming = method.client_streaming
        if streaming != method.server_streaming:
            raise TypeError(f"{method.name}: only unary and bidirectional methods are served")
        make = (
            grpc.stream_stream_rpc_method_handler
            if streaming
            else grpc.unary_unary_rpc_method_handler
        )
        handlers[method.name] = make(
            getattr(servicer, method.name),
            request_deserializer=_lenient(getattr(policy_pb2, method.input_type.name)),
            response_serializer=getattr(policy_pb2, method.output_type.name).SerializeToString,
        )
    return handlers


# ---- the servicer -----------------------------------------------------------------------------


async def _abort_with(context: grpc.aio.ServicerContext, error: Exception) -> NoReturn:
    """The one mapping from exceptions to gRPC status codes (docs/protocol.md)."""
    if isinstance(error, ServiceError):
        log.info("gRPC call refused: %s %s", error.code, error.message)
        await context.abort(grpc.StatusCode[error.grpc_status], error.message)
    log.error("gRPC call failed", exc_info=error)
    await context.abort(grpc.StatusCode.INTERNAL, "internal server error; see the server log")


def _unary(
    handler: Callable[[PolicyServicer, Request, grpc.aio.ServicerContext], Awaitable[Reply]],
) -> Callable[[PolicyServicer, Request, grpc.aio.ServicerContext], Awaitable[Reply]]:
    """Error mapping and request metrics around a unary handler."""

    @functools.wraps(handler)
    async def wrapper(
        self: PolicyServicer, request: Request, context: grpc.aio.ServicerContext
    ) -> Reply:
        started, status = time.perf_counter(), "OK"
        try:
            return await handler(self, _well_formed(request), context)
        except asyncio.CancelledError:
            status = CLIENT_CLOSED  # the client cancelled or went away: nobody to answer
            raise
        except Exception as error:
            status = error.grpc_status if isinstance(error, ServiceError) else "INTERNAL"
            await _abort_with(context, error)
        finally:
            seconds = time.perf_counter() - started
            self.service.metrics.observe_request("grpc", handler.__name__, status, seconds)

    return wrapper


class PolicyServicer(policy_pb2_grpc.PolicyServiceServicer):
    def __init__(self, service: PolicyService, api_keys: ApiKeys) -> None:
        self.service = service
        self.api_keys = api_keys

    def _caller(self, context: grpc.aio.ServicerContext) -> Caller:
        headers = dict(context.invocation_metadata() or ())
        return self.api_keys.authenticate(headers.get("authorization"))

    @_unary
    async def GetMetadata(self, request: Any, context: grpc.aio.ServicerContext) -> Any:
        self._caller(context)
        return metadata_to_proto(self.service.metadata)

    @_unary
    async def CreateSession(self, request: Any, context: grpc.aio.ServicerContext) -> Any:
        seed = request.seed if request.HasField("seed") else None
        session = await self.service.create_session(
            request.instruction, seed, self._caller(context)
        )
        return session_to_proto(session)

    @_unary
    async def GetSession(self, request: Any, context: grpc.aio.ServicerContext) -> Any:
        session = await self.service.get_session(request.session_id, self._caller(context))
        return session_to_proto(session)

    @_unary
    async def Act(self, request: Any, context: grpc.aio.ServicerContext) -> Any:
        received = time.perf_counter()
        return await self._act(request, self._caller(context), received)

    @_unary
    async def CloseSession(self, request: Any, context: grpc.aio.ServicerContext) -> Any:
        await self.service.close_session(request.session_id, self._caller(context))
        return policy_pb2.CloseSessionReply()

    async def StreamAct(
        self, request_iterator: AsyncIterator[Any], context: grpc.aio.ServicerContext
    ) -> AsyncIterator[Any]:
        """Replies in request order; the first error ends the stream with its status."""
        started, status = time.perf_counter(), "OK"
        try:
            caller = self._caller(context)
            async for request in request_iterator:
                yield await self._act(_well_formed(request), caller, time.perf_counter())
        except asyncio.CancelledError:
            status = CLIENT_CLOSED
            raise
        except Exception as error:
            status = error.grpc_status if isinstance(error, ServiceError) else "INTERNAL"
            await _abort_with(context, error)
        finally:
            seconds = time.perf_counter() - started
            self.service.metrics.observe_request("grpc", "StreamAct", status, seconds)

    async def _act(self, request: Any, caller: Caller, received: float) -> Any:
        decode_started = time.perf_counter()
        observation = observation_from_proto(request)
        timing = RequestTiming(received, (time.perf_counter() - decode_started) * 1000.0)
        reply = await self.service.act(
            request.session_id, request.step, observation, caller, timing
        )
        encode_started = time.perf_counter()
        message = reply_to_proto(reply)
        self.service.metrics.observe_stages(
            {"encode_reply": (time.perf_counter() - encode_started) * 1000.0}
        )
        return message


# ---- the server -------------------------------------------------------------------------------


class GrpcFrontend:
    """A `grpc.aio` server with the policy service and the health service."""

    def __init__(self, service: PolicyService, api_keys: ApiKeys, max_message_bytes: int) -> None:
        self.servicer = PolicyServicer(service, api_keys)
        self.max_message_bytes = max_message_bytes
        self.health = health.aio.HealthServicer()
        self.server: grpc.aio.Server | None = None

    async def start(self, host: str, port: int) -> int:
        """Listen on host:port (0: any free port) and serve, health NOT_SERVING; the port."""
        # Built here, not in __init__: a grpc.aio server belongs to the loop it is created in.
        self.server = grpc.aio.server(
            options=[
                ("grpc.max_receive_message_length", self.max_message_bytes),
                ("grpc.max_send_message_length", self.max_message_bytes),
            ]
        )
        handlers = method_handlers(self.servicer)
        self.server.add_generic_rpc_handlers(
            (grpc.method_handlers_generic_handler(SERVICE_NAME, handlers),)
        )
        self.server.add_registered_method_handlers(SERVICE_NAME, handlers)
        health_pb2_grpc.add_HealthServicer_to_server(self.health, self.server)
        bound = self.server.add_insecure_port(f"{_grpc_host(host)}:{port}")
        if bound == 0:
            raise OSError(f"gRPC cannot listen on {host}:{port}")
        await self._set_health(health_pb2.HealthCheckResponse.NOT_SERVING)
        await self.server.start()
        return bound

    async def mark_serving(self) -> None:
        await self._set_health(health_pb2.HealthCheckResponse.SERVING)

    async def stop(self, grace_s: float) -> None:
        if self.server is not None:
            await self._set_health(health_pb2.HealthCheckResponse.NOT_SERVING)
            await self.server.stop(grace_s)

    async def _set_health(self, status: int) -> None:
        for name in ("", SERVICE_NAME):
            await self.health.set(name, status)


def _grpc_host(host: str) -> str:
    return f"[{host}]" if ":" in host and not host.startswith("[") else host
