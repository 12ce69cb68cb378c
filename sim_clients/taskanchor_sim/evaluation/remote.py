"""Evaluation against a running server: worker processes, each with its own client and envs.

Stopping (Ctrl-C, or an episode that failed): the terminal sends SIGINT to every process of
the foreground group, workers included. Workers never act on it (they start with it blocked,
then ignore it); the parent alone turns it into `KeyboardInterrupt`. The parent then sets a
shared stop event: a worker's episode ends at its next policy call, its session is closed on
the server, and episodes not yet begun end before they open one. After a grace period the
pool is terminated (SIGTERM, which kills a worker at once wherever it is blocked).
"""

from __future__ import annotations

import multiprocessing
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from multiprocessing.pool import IMapIterator, Pool
from multiprocessing.synchronize import Event
from typing import Any, Literal

from taskanchor_client import connect
from taskanchor_client.errors import PolicyServerError
from taskanchor_client.runtime import ExecutionProtocol
from taskanchor_client.session import PolicyClient
from taskanchor_sim.evaluation.episode import EpisodeOutcome
from taskanchor_sim.evaluation.runner import EvalJob, SessionOpener, run_jobs

Transport = Literal["http", "grpc"]
STOP_GRACE_S = 10.0  # how long stopped workers get to end their episodes and close sessions


@dataclass(frozen=True)
class ServerTarget:
    url: str
    transport: Transport | None = None  # None: from the URL's scheme
    api_key: str | None = None
    encoding: str = "msgpack"  # HTTP body encoding

    @property
    def resolved_transport(self) -> Transport:
        if self.transport is not None:
            return self.transport
        return "grpc" if self.url.startswith("grpc://") else "http"

    def connect(self) -> PolicyClient:
        options: dict[str, Any] = {"api_key": self.api_key}
        if self.resolved_transport == "http":
            options["encoding"] = self.encoding
        return connect(self.url, transport=self.transport, **options)


def server_opener(client: PolicyClient) -> SessionOpener:
    """Sessions on the server, closed when the episode ends or fails. A Ctrl-C while one is
    being opened or closed is raised once the call has returned: raised inside it, the session
    the server had just opened would be lost to the client and stay open on the server."""

    @contextmanager
    def open_session(instruction: str, seed: int) -> Iterator[Any]:
        session = None
        try:
            with _sigint_held():
                session = client.create_session(instruction, seed=seed)
            yield session
        except BaseException:
            if session is not None:
                # Best effort: the episode's own error is the one to report, not a failed close.
                with suppress(PolicyServerError), _sigint_held():
                    session.close()
            raise
        with _sigint_held():
            session.close()

    return open_session


class Stopped(Exception):
    """The parent stopped the run: raised in a worker's episode at its next policy call."""


class _StoppableSession:
    """A session whose `act` raises `Stopped` once the stop event is set."""

    def __init__(self, session: Any, stop: Event) -> None:
        self.session, self.stop = session, stop

    def act(self, observation: Any) -> Any:
        if self.stop.is_set():
            raise Stopped
        return self.session.act(observation)


def _stoppable_opener(client: PolicyClient, stop: Event) -> SessionOpener:
    opener = server_opener(client)

    @contextmanager
    def open_session(instruction: str, seed: int) -> Iterator[Any]:
        if stop.is_set():
            raise Stopped
        with opener(instruction, seed) as session:
            yield _StoppableSession(session, stop)

    return open_session


_worker: dict[str, Any] = {}  # per worker process: its client, protocol, envs, stop event


def _init_worker(
    target: ServerTarget, protocol: ExecutionProtocol, proprioception: str, stop: Event
) -> None:
    # Started with SIGINT blocked (`_sigint_held`); ignoring it also drops one already pending.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _worker.update(
        client=target.connect(),
        protocol=protocol,
        proprioception=proprioception,
        envs={},
        stop=stop,
    )


@contextmanager
def _sigint_held() -> Iterator[None]:
    """A Ctrl-C during the block is raised on leaving it, never inside it and never lost.

    SIGINT is blocked in this thread, so processes spawned meanwhile inherit the block (a
    Ctrl-C during their start-up imports prints no traceback from them); and the Python handler
    only records it, since another thread of this process (tqdm's monitor) may take the signal,
    and an interrupt in the middle of starting a worker would leave it reading half its start-up
    data (an EOFError traceback after our message)."""
    main = threading.current_thread() is threading.main_thread()
    if not main or signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        yield  # nothing to hold: Python handles signals in the main thread only; a worker ignores
        return
    taken: list[int] = []
    handler = signal.signal(signal.SIGINT, lambda number, _: taken.append(number))
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
        signal.signal(signal.SIGINT, handler)
    if taken:
        raise KeyboardInterrupt


def _run_one(job: EvalJob) -> tuple[EvalJob, EpisodeOutcome]:
    opener = _stoppable_opener(_worker["client"], _worker["stop"])
    return next(
        run_jobs(
            [job],
            opener,
            _worker["protocol"],
            envs=_worker["envs"],
            proprioception=_worker["proprioception"],
        )
    )


def _stop(pool: Pool, stop: Event, finished: IMapIterator | None) -> None:
    """Stop the workers' episodes, give them `STOP_GRACE_S` to close their sessions (what they
    return now is dropped; a second Ctrl-C ends the wait), then terminate the pool."""
    stop.set()
    deadline = time.monotonic() + STOP_GRACE_S
    with suppress(KeyboardInterrupt):
        while finished is not None and (left := deadline - time.monotonic()) > 0:
            try:
                finished.next(timeout=left)
            except (StopIteration, multiprocessing.TimeoutError):
                break
            except Exception:  # `Stopped`, or the errors of a run being stopped: expected now
                continue
    pool.terminate()


def run_remote(
    jobs: Sequence[EvalJob],
    target: ServerTarget,
    protocol: ExecutionProtocol,
    workers: int,
    proprioception: str = "pose",
) -> Iterator[tuple[EvalJob, EpisodeOutcome]]:
    """Episodes in `workers` processes (one process runs them in this one), in completion order.

    A failed episode raises `EpisodeFailed` here. Close the iterator (or let an exception end
    the loop over it) to stop the run: the workers are stopped as the module docstring says.
    """
    workers = min(workers, len(jobs))
    if workers <= 1:
        client = target.connect()
        try:
            yield from run_jobs(
                jobs, server_opener(client), protocol, proprioception=proprioception
            )
        finally:
            client.close()
        return
    context = multiprocessing.get_context("spawn")
    stop = context.Event()
    pool: Pool | None = None
    finished: IMapIterator | None = None
    initargs = (target, protocol, proprioception, stop)
    try:
        with _sigint_held():
            pool = context.Pool(workers, initializer=_init_worker, initargs=initargs)
            finished = pool.imap_unordered(_run_one, jobs)
        yield from finished
    except BaseException:
        if pool is not None:
            _stop(pool, stop, finished)
        raise
    else:
        pool.close()
    finally:
        if pool is not None:
            pool.join()
