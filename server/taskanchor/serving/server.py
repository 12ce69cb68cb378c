"""One server process: uvicorn (HTTP and the WebSocket) and a `grpc.aio` server in one event loop,
three frontends over one `PolicyService`.

Start-up: listen first, then load and warm up the policy in the inference thread, so /healthz
answers at once and /readyz (and gRPC health) turn ready when the model is. Shutdown (SIGTERM or
SIGINT): stop accepting, give in-flight calls `shutdown_grace_s` to finish, then stop the batcher.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
from collections.abc import Iterator

import torch
import uvicorn

from taskanchor.policy import Policy, load_policy
from taskanchor.policy.plugin import plugin_policy
from taskanchor.policy.precision import with_precision
from taskanchor.serving.auth import ApiKeys
from taskanchor.serving.config import ModelConfig, ServerConfig
from taskanchor.serving.errors import StoreUnavailable
from taskanchor.serving.metrics import ServerMetrics
from taskanchor.serving.service import PolicyLoader, PolicyService
from taskanchor.serving.sessions import EvictionListener, InMemorySessionStore, SessionStore
from taskanchor.serving.transports.grpc import GrpcFrontend
from taskanchor.serving.transports.http import HttpFrontend
from taskanchor.serving.transports.websocket import PATH as OPENPI_PATH
from taskanchor.serving.transports.websocket import OpenpiWebSocket

log = logging.getLogger(__name__)


def checkpoint_loader(model: ModelConfig) -> PolicyLoader:
    """Loads the configured policy; it runs in the inference thread, where the threads apply."""

    def load() -> Policy:
        if model.threads is not None:
            torch.set_num_threads(model.threads)
        device = model.device
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        if model.policy is not None:
            policy = plugin_policy(model.policy, memory_path=model.memory_path, device=device)
        else:
            policy = load_policy(model.checkpoint, memory_path=model.memory_path, device=device)
        return with_precision(policy, model.precision)

    return load


def session_store(config: ServerConfig, on_evict: EvictionListener) -> SessionStore:
    """The store `config.session_store` names; Redis needs the `taskanchor[redis]` extra."""
    if config.session_store == "memory":
        return InMemorySessionStore(config.sessions, on_evict=on_evict)
    try:
        from taskanchor.serving.redis_store import RedisSessionStore
    except ImportError as error:
        raise OSError(
            f"--session-store {config.session_store} needs the Redis client: "
            "pip install 'taskanchor[redis]'"
        ) from error
    return RedisSessionStore(
        config.session_store, config.sessions, config.snapshot_every, on_evict=on_evict
    )


class _Uvicorn(uvicorn.Server):
    """uvicorn without its own signal handlers: `serve` handles signals for both servers."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


class PolicyServer:
    def __init__(self, config: ServerConfig, loader: PolicyLoader, api_keys: ApiKeys) -> None:
        self.config = config
        self.metrics = ServerMetrics()
        self.store = session_store(config, self.metrics.observe_eviction)
        self.service = PolicyService(loader, self.store, config.batching, self.metrics)
        app = HttpFrontend(self.service, api_keys, config.max_request_bytes).build_app()
        app.add_api_websocket_route(OPENPI_PATH, OpenpiWebSocket(self.service, api_keys))
        self._uvicorn = _Uvicorn(
            uvicorn.Config(
                app,
                host=config.host,
                port=config.http_port,
                lifespan="off",
                log_config=None,
                access_log=False,
                ws_max_size=config.max_request_bytes,
                timeout_graceful_shutdown=math.ceil(config.shutdown_grace_s),
            )
        )
        self._grpc = (
            None
            if config.grpc_port is None
            else GrpcFrontend(self.service, api_keys, config.max_request_bytes)
        )
        self.http_port: int | None = None
        self.grpc_port: int | None = None
        self._http_task: asyncio.Task[None] | None = None
        self._load_task: asyncio.Task[None] | None = None
        self._sweep_task: asyncio.Task[None] | None = None

    async def start(self) -> None:
        """Listen on both ports and start loading the policy."""
        sock = self._uvicorn.config.bind_socket()
        self.http_port = sock.getsockname()[1]
        self._http_task = asyncio.create_task(self._uvicorn.serve(sockets=[sock]), name="http")
        if self._grpc is not None:
            self.grpc_port = await self._grpc.start(self.config.host, self.config.grpc_port or 0)
        while not self._uvicorn.started:
            if self._http_task.done():  # failed to start: raise its error
                await self._http_task
            await asyncio.sleep(0.01)
        log.info(
            "listening: HTTP and ws://%s:%s%s, gRPC %s",
            self.config.host,
            self.http_port,
            OPENPI_PATH,
            "off" if self.grpc_port is None else f"{self.config.host}:{self.grpc_port}",
        )
        self._load_task = asyncio.create_task(self._load(), name="load")
        self._sweep_task = asyncio.create_task(self._sweep(), name="sweep")

    async def run(self, stop: asyncio.Event) -> None:
        """Serve until `stop` is set; raises if the policy failed to load."""
        await self.start()
        assert self._load_task is not None
        stopping = asyncio.create_task(stop.wait())
        done, _ = await asyncio.wait(
            {stopping, self._load_task}, return_when=asyncio.FIRST_COMPLETED
        )
        try:
            if self._load_task in done:
                self._load_task.result()  # raises when loading failed
            await stopping
        finally:
            stopping.cancel()
            await self.stop()

    async def stop(self) -> None:
        log.info("shutting down: finishing in-flight calls")
        self._uvicorn.should_exit = True
        stops = [task for task in (self._http_task,) if task is not None]
        if self._grpc is not None:
            stops.append(asyncio.create_task(self._grpc.stop(self.config.shutdown_grace_s)))
        await asyncio.gather(*stops, return_exceptions=True)
        background = [t for t in (self._load_task, self._sweep_task) if t is not None]
        for task in background:
            task.cancel()
        await asyncio.gather(*background, return_exceptions=True)
        await self.service.close()
        await self.store.close()

    async def _load(self) -> None:
        await self.service.load()
        if self._grpc is not None:
            await self._grpc.mark_serving()

    async def _sweep(self) -> None:
        while True:
            await asyncio.sleep(self.config.sweep_interval_s)
            try:
                expired = await self.service.expire_idle_sessions()
            except StoreUnavailable as error:  # the next sweep tries again
                log.warning("idle sweep skipped: %s", error.message)
                continue
            if expired:
                log.info("evicted %d idle sessions", expired)


def serve(config: ServerConfig, api_keys: ApiKeys) -> int:
    """Run the server of `config` until SIGTERM or SIGINT; the exit status."""

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(signum, stop.set)
        await PolicyServer(config, checkpoint_loader(config.model), api_keys).run(stop)

    try:
        asyncio.run(main())
    except (OSError, ValueError) as error:  # a port in use, a policy that cannot be loaded
        log.error("cannot serve: %s", error)
        return 1
    except Exception:
        log.exception("the server failed")
        return 1
    return 0
