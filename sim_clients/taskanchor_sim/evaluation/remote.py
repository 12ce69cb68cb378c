"""Evaluation against a running server: worker processes, each with its own client and envs.

Ctrl-C: the terminal sends SIGINT to every process of the foreground group, workers included.
Workers ignore it; the parent alone turns it into `KeyboardInterrupt`, and on its way out
terminates the pool. A worker takes that SIGTERM as `SystemExit`, so the episode it is in
unwinds: its session is closed on the server and the process exits without a traceback.
"""

from __future__ import annotations

import multiprocessing
import signal
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from types import FrameType
from typing import Any, Literal

from taskanchor_client import connect
from taskanchor_client.runtime import ExecutionProtocol
from taskanchor_client.session import PolicyClient
from taskanchor_sim.evaluation.episode import EpisodeOutcome
from taskanchor_sim.evaluation.runner import EvalJob, SessionOpener, run_jobs

Transport = Literal["http", "grpc"]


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
    @contextmanager
    def open_session(instruction: str, seed: int) -> Iterator[Any]:
        session = client.create_session(instruction, seed=seed)
        try:
            yield session
        finally:
            session.close()

    return open_session


_worker: dict[str, Any] = {}  # per worker process: its client, protocol and envs


def _exit_on_sigterm(signum: int, frame: FrameType | None) -> None:
    sys.exit(128 + signum)


def _init_worker(target: ServerTarget, protocol: ExecutionProtocol) -> None:
    # Also set here, not only inherited at spawn: the pool starts replacement workers later.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    _worker["client"] = target.connect()
    _worker["protocol"] = protocol
    _worker["envs"] = {}


def _run_one(job: EvalJob) -> tuple[EvalJob, EpisodeOutcome]:
    opener = server_opener(_worker["client"])
    return next(run_jobs([job], opener, _worker["protocol"], envs=_worker["envs"]))


def run_remote(
    jobs: Sequence[EvalJob], target: ServerTarget, protocol: ExecutionProtocol, workers: int
) -> Iterator[tuple[EvalJob, EpisodeOutcome]]:
    """Episodes in `workers` processes (one process runs them in this one), in completion order.

    A failed episode raises `EpisodeFailed` here; the other workers are then stopped.
    """
    workers = min(workers, len(jobs))
    if workers <= 1:
        client = target.connect()
        try:
            yield from run_jobs(jobs, server_opener(client), protocol)
        finally:
            client.close()
        return
    context = multiprocessing.get_context("spawn")
    # Spawned with SIGINT ignored (a disposition a new interpreter keeps), so that a Ctrl-C
    # during a worker's start-up imports does not print a traceback from it either.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        pool = context.Pool(workers, initializer=_init_worker, initargs=(target, protocol))
    finally:
        signal.signal(signal.SIGINT, previous)
    try:
        yield from pool.imap_unordered(_run_one, jobs)
    except BaseException:
        pool.terminate()
        raise
    else:
        pool.close()
    finally:
        pool.join()
