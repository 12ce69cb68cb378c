"""The HTTP frontend (FastAPI): decode, call the service, encode; nothing else lives here.

Bodies are msgpack or JSON (docs/protocol.md); the size limit is enforced while the body is
read, before anything parses it. Service errors become `{"error": {...}}` with their status.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import swagger_ui_bundle
from fastapi import FastAPI, Request, Response
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from starlette.exceptions import HTTPException
from starlette.requests import ClientDisconnect
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from taskanchor import __version__
from taskanchor.serving.auth import ApiKeys, Caller
from taskanchor.serving.errors import BadRequest, ServiceError, TooLarge
from taskanchor.serving.metrics import CLIENT_CLOSED, ServerMetrics
from taskanchor.serving.metrics import CONTENT_TYPE as METRICS_CONTENT_TYPE
from taskanchor.serving.service import PolicyService, RequestTiming
from taskanchor.serving.transports import schemas
from taskanchor.serving.transports.wire import (
    Encoding,
    decode_map,
    encode,
    error_to_wire,
    metadata_to_wire,
    reply_encoding,
    reply_to_wire,
    request_encoding,
    session_to_wire,
)

log = logging.getLogger(__name__)

DESCRIPTION = """\
The TaskAnchor policy server: episode sessions that own a memory bank, and act calls that return
an action chunk and the predicted task-state coordinate. Request bodies are `application/json`
(arrays as nested lists) or `application/msgpack` (arrays as openpi encodes them); the reply uses
the request's encoding. The wire protocol is docs/protocol.md in the repository.
"""

_ERRORS = {
    400: "malformed body or field, or an instruction the model cannot read",
    401: "missing or unknown API key",
    404: "no such session (unknown, expired, evicted, closed, or another key's): create a new one",
    409: "step out of order, or a retry with a different observation",
    413: "body larger than the server's limit",
    415: "Content-Type neither application/json nor application/msgpack",
    422: "observation does not match /v1/metadata",
    429: "the session limit (the key's quota or the server's) is full of active sessions",
    503: "model still loading, or the session store unreachable",
    507: "the session memory budget cannot hold the new session or the step; nothing changed",
}
_OUTCOME = "taskanchor.outcome"  # scope key: an outcome that has no HTTP status
DOCS_ASSETS = Path(swagger_ui_bundle.swagger_ui_path)  # Swagger UI, served from the package
_ASSETS = ("swagger-ui-bundle.js", "swagger-ui.css", "favicon-32x32.png")
DASHBOARD_PAGE = (Path(__file__).parents[1] / "dashboard.html").read_text()


def _both_encodings(model: type) -> dict[str, Any]:
    ref = {"schema": {"$ref": f"#/components/schemas/{model.__name__}"}}
    return {"application/json": ref, "application/msgpack": ref}


def _errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    return {
        code: {"description": _ERRORS[code], "content": _both_encodings(schemas.ErrorReply)}
        for code in codes
    }


def _responses(model: type, status: int, *errors: int) -> dict[int | str, dict[str, Any]]:
    success = {"model": model, "description": "success", "content": _both_encodings(model)}
    return {status: success, **_errors(*errors)}


def _body(model: type) -> dict[str, Any]:
    return {"requestBody": {"required": True, "content": _both_encodings(model)}}


def _session_links() -> dict[str, Any]:
    """What a created session's id leads to (OpenAPI links: schemathesis follows them)."""
    parameters = {"session_id": "$response.body#/session_id"}
    return {
        name: {"operationId": name, "parameters": parameters}
        for name in ("get_session", "act", "close_session")
    }


@dataclass(frozen=True)
class _Call:
    caller: Caller
    encoding: Encoding
    body: dict[str, Any]
    timing: RequestTiming


class HttpFrontend:
    def __init__(self, service: PolicyService, api_keys: ApiKeys, max_request_bytes: int) -> None:
        self.service = service
        self.api_keys = api_keys
        self.max_request_bytes = max_request_bytes

    def build_app(self) -> FastAPI:
        # FastAPI's own /docs loads Swagger UI from a CDN and, like /openapi.json, takes no
        # key: both are served below instead.
        app = FastAPI(
            title="TaskAnchor policy server",
            version=__version__,
            description=DESCRIPTION,
            openapi_url=None,
            docs_url=None,
            redoc_url=None,
        )
        app.add_middleware(_RequestMetrics, metrics=self.service.metrics)
        app.add_exception_handler(ServiceError, self._service_error)
        app.add_exception_handler(HTTPException, self._http_error)
        app.add_exception_handler(ClientDisconnect, self._client_closed)
        app.add_exception_handler(Exception, self._unexpected_error)
        self._add_routes(app)
        self._add_docs(app)
        return app

    def _add_routes(self, app: FastAPI) -> None:
        def route(path: str, endpoint: Any, method: str, **options: Any) -> None:
            app.add_api_route(
                path, endpoint, methods=[method], operation_id=endpoint.__name__, **options
            )

        route("/healthz", self.healthz, "GET", responses=_responses(schemas.Health, 200))
        route("/readyz", self.readyz, "GET", responses=_responses(schemas.Health, 200, 503))
        route(
            "/metrics",
            self.metrics,
            "GET",
            response_class=Response,
            responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
        )
        route(
            "/v1/metadata",
            self.metadata,
            "GET",
            responses=_responses(schemas.Metadata, 200, 401, 503),
        )
        created = _responses(schemas.Session, 201, 400, 401, 413, 415, 429, 503, 507)
        created[201]["links"] = _session_links()
        route(
            "/v1/sessions",
            self.create_session,
            "POST",
            status_code=201,
            responses=created,
            openapi_extra=_body(schemas.CreateSessionRequest),
        )
        route(
            "/v1/sessions/{session_id}",
            self.get_session,
            "GET",
            responses=_responses(schemas.Session, 200, 400, 401, 404, 503),
        )
        route(
            "/v1/sessions/{session_id}",
            self.close_session,
            "DELETE",
            status_code=204,
            response_class=Response,
            responses={204: {"description": "closed"}, **_errors(400, 401, 404, 503)},
        )
        act_errors = (400, 401, 404, 409, 413, 415, 422, 503, 507)
        route(
            "/v1/sessions/{session_id}/act",
            self.act,
            "POST",
            responses=_responses(schemas.ActReply, 200, *act_errors),
            openapi_extra=_body(schemas.ActRequest),
        )
        route(
            "/act",
            self.act_by_body,
            "POST",
            responses=_responses(schemas.ActReply, 200, *act_errors),
            openapi_extra=_body(schemas.ActBySessionRequest),
        )

    def _add_docs(self, app: FastAPI) -> None:
        """/openapi.json and Swagger UI at /docs, from the package (no CDN), behind the key."""
        document = schemas.OpenApiDocument(app, self.api_keys.enabled)

        async def openapi(request: Request) -> Response:
            self._caller(request)
            metadata = self.service.metadata if self.service.ready else None
            return JSONResponse(document.render(metadata))

        async def docs(request: Request) -> Response:
            self._caller(request)
            return get_swagger_ui_html(
                openapi_url="/openapi.json",
                title=f"{app.title} - Swagger UI",
                swagger_js_url="/docs/swagger-ui-bundle.js",
                swagger_css_url="/docs/swagger-ui.css",
                swagger_favicon_url="/docs/favicon-32x32.png",
            )

        async def asset(name: str, request: Request) -> Response:
            self._caller(request)
            if name not in _ASSETS:
                raise HTTPException(404, "no such file")
            return FileResponse(DOCS_ASSETS / name)

        app.add_api_route("/openapi.json", openapi, methods=["GET"], include_in_schema=False)
        app.add_api_route("/", self.dashboard_page, methods=["GET"], include_in_schema=False)
        app.add_api_route("/v1/dashboard", self.dashboard, methods=["GET"], include_in_schema=False)
        app.add_api_route("/docs", docs, methods=["GET"], include_in_schema=False)
        app.add_api_route("/docs/{name}", asset, methods=["GET"], include_in_schema=False)

    # ---- endpoints --------------------------------------------------------------------------

    async def healthz(self) -> Response:
        """Alive: answers while the process runs, also during a model forward."""
        return self._reply({"status": "ok"}, Encoding.JSON)

    async def readyz(self) -> Response:
        """200 once the model is loaded and warmed up and the session store answers, else 503."""
        await self.service.check_ready()
        return self._reply({"status": "ready"}, Encoding.JSON)

    async def metrics(self) -> Response:
        """Prometheus metrics: requests, stage latencies, batch sizes, sessions."""
        return Response(self.service.metrics.render(), media_type=METRICS_CONTENT_TYPE)

    async def dashboard_page(self) -> Response:
        """The live dashboard: a page of its own that reads /v1/dashboard (no data in it, so it
        loads without a key and asks for one when the server wants it)."""
        return HTMLResponse(DASHBOARD_PAGE)

    async def dashboard(self, request: Request) -> Response:
        """What the dashboard shows, for the caller's key: JSON."""
        return JSONResponse(await self.service.dashboard(self._caller(request)))

    async def metadata(self, request: Request) -> Response:
        """What the model is and what an observation must hold."""
        self._caller(request)
        return self._reply(metadata_to_wire(self.service.metadata), self._encoding(request))

    async def create_session(self, request: Request) -> Response:
        """Start an episode: `{"instruction", "seed"?}` -> 201 session."""
        call = await self._read(request)
        session = await self.service.create_session(
            _field(call.body, "instruction"), call.body.get("seed"), call.caller
        )
        return self._reply(session_to_wire(session), call.encoding, status=201)

    async def get_session(self, session_id: str, request: Request) -> Response:
        """The session's progress: next step, memory frames, last coordinate."""
        session = await self.service.get_session(session_id, self._caller(request))
        return self._reply(session_to_wire(session), self._encoding(request))

    async def close_session(self, session_id: str, request: Request) -> Response:
        """End the episode and free its memory."""
        await self.service.close_session(session_id, self._caller(request))
        return Response(status_code=204)

    async def act(self, session_id: str, request: Request) -> Response:
        """One replanning step of the session: `{"step", "observation"}` -> the action chunk."""
        call = await self._read(request)
        return await self._act(call, session_id)

    async def act_by_body(self, request: Request) -> Response:
        """The same as `/v1/sessions/{id}/act`, the session id in the body."""
        call = await self._read(request)
        return await self._act(call, _field(call.body, "session_id"))

    # ---- the pieces -------------------------------------------------------------------------

    async def _act(self, call: _Call, session_id: object) -> Response:
        reply = await self.service.act(
            session_id,
            _field(call.body, "step"),
            _field(call.body, "observation"),
            call.caller,
            call.timing,
        )
        started = time.perf_counter()
        response = self._reply(reply_to_wire(reply), call.encoding)
        self.service.metrics.observe_stages({"encode_reply": _ms_since(started)})
        return response

    def _caller(self, request: Request) -> Caller:
        return self.api_keys.authenticate(request.headers.get("authorization"))

    @staticmethod
    def _encoding(request: Request) -> Encoding:
        return reply_encoding(request.headers.get("content-type"), request.headers.get("accept"))

    async def _read(self, request: Request) -> _Call:
        received = time.perf_counter()
        caller = self._caller(request)
        encoding = request_encoding(request.headers.get("content-type"))
        raw = await _read_limited(request, self.max_request_bytes)
        started = time.perf_counter()
        body = decode_map(raw, encoding)
        return _Call(caller, encoding, body, RequestTiming(received, _ms_since(started)))

    @staticmethod
    def _reply(value: Any, encoding: Encoding, status: int = 200) -> Response:
        return Response(encode(value, encoding), status_code=status, media_type=encoding.media_type)

    async def _service_error(self, request: Request, error: Exception) -> Response:
        assert isinstance(error, ServiceError)
        # The route's template, not its path: a refused request's log line names no session.
        log.info("%s %s: %s %s", request.method, _template(request), error.code, error.message)
        return self._reply(error_to_wire(error), self._encoding(request), status=error.http_status)

    async def _http_error(self, request: Request, error: Exception) -> Response:
        assert isinstance(error, HTTPException)
        code = {404: "not_found", 405: "method_not_allowed"}.get(error.status_code, "bad_request")
        headers = dict(error.headers or {})
        if error.status_code == 405:  # every method of the path, not only its first route's
            headers["Allow"] = ", ".join(_allowed_methods(request))
        body = {
            "error": {
                "code": code,
                "message": f"{request.method} {_template(request)}: {error.detail}",
            }
        }
        return Response(
            encode(body, Encoding.JSON),
            status_code=error.status_code,
            media_type=Encoding.JSON.media_type,
            headers=headers,
        )

    async def _client_closed(self, request: Request, error: Exception) -> Response:
        # Not a server fault (flaky robot Wi-Fi): counted as its own outcome, logged once.
        request.scope[_OUTCOME] = CLIENT_CLOSED
        log.info(
            "%s %s: the client closed the connection mid-request",
            request.method,
            _template(request),
        )
        return Response(status_code=499)  # nobody reads it: uvicorn drops sends after a close

    async def _unexpected_error(self, request: Request, error: Exception) -> Response:
        # The traceback goes to the server log; the client gets a message, never the trace.
        log.error("%s %s failed", request.method, request.url.path, exc_info=error)
        message = "internal server error; see the server log"
        body = {"error": {"code": "internal", "message": message}}
        return self._reply(body, self._encoding(request), status=500)


def _field(body: dict[str, Any], name: str) -> Any:
    if name not in body:
        raise BadRequest(f"the body lacks the field {name!r}; see /docs for the request schema")
    return body[name]


def _ms_since(started: float) -> float:
    return (time.perf_counter() - started) * 1000.0


async def _read_limited(request: Request, limit: int) -> bytes:
    """The body, refused with 413 as soon as it is known to exceed `limit` bytes."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise _too_large(limit, int(declared))
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > limit:
            raise _too_large(limit)
    return bytes(body)


def _too_large(limit: int, size: int | None = None) -> TooLarge:
    of_size = "" if size is None else f" of {size} bytes"
    return TooLarge(
        f"request body{of_size} exceeds the server's limit of {limit} bytes "
        "(taskanchor serve --max-request-mb); send fewer or smaller images"
    )


def _template(request: Request) -> str:
    """The matched route's path template (`/v1/sessions/{session_id}`), else the path."""
    route = request.scope.get("route")
    return getattr(route, "path", None) or request.url.path


def _allowed_methods(request: Request) -> list[str]:
    """The methods of every route whose path matches the request's."""
    methods: set[str] = set()
    for route in request.app.routes:
        route_methods = getattr(route, "methods", None)
        if route_methods and route.matches(request.scope)[0] is not Match.NONE:
            methods |= route_methods
    return sorted(methods)


class _RequestMetrics:
    """ASGI middleware: every HTTP request counted by route template and status, and timed."""

    def __init__(self, app: ASGIApp, metrics: ServerMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def send_with_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_with_status)
        finally:
            route = scope.get("route")
            endpoint = getattr(route, "path", "unmatched")
            seconds = time.perf_counter() - started
            outcome = scope.get(_OUTCOME, str(status))
            self.metrics.observe_request("http", endpoint, outcome, seconds)
