"""Evaluation runs: many (task, seed) episodes against one policy, then results, videos, plots,
an HTML report (`report.py`) and optionally a rerun recording (`rerun_log.py`).

`run_jobs` takes a `SessionOpener`: a callable that opens a policy session for a task's
instruction and a seed. A remote server (`remote.py`) and an in-process policy (the server
package's `taskanchor evaluate`) both provide one, so both are evaluated by the same code.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from taskanchor_client.errors import PolicyServerError
from taskanchor_client.runtime import ExecutionProtocol
from taskanchor_sim.evaluation.episode import EpisodeOutcome, run_episode
from taskanchor_sim.evaluation.plots import plot_coordinates
from taskanchor_sim.evaluation.report import EpisodeMedia, write_report
from taskanchor_sim.evaluation.rerun_log import write_rerun
from taskanchor_sim.evaluation.results import build_results, write_results
from taskanchor_sim.metrics import EpisodeResult
from taskanchor_sim.rollout import make_env, run_expert_episode
from taskanchor_sim.tasks import TASKS
from taskanchor_sim.video import compose_frame, write_mp4

SessionOpener = Callable[[str, int], AbstractContextManager[Any]]  # (instruction, seed) -> session


@dataclass(frozen=True)
class EvalJob:
    task: str
    seed: int
    keep_frames: bool  # record a video of this episode


class EpisodeFailed(Exception):
    """A call to the policy server failed in an episode (after the client's retries): which
    episode, and the server's or the transport's message.

    Built from plain values so that it crosses from a worker process to the parent (pickling
    an exception calls its class with `args`).
    """

    def __init__(self, task: str, seed: int, reason: str) -> None:
        super().__init__(task, seed, reason)
        self.task, self.seed, self.reason = task, seed, reason

    def __str__(self) -> str:
        return f"{self.task} seed {self.seed}: {self.reason}"


def plan_jobs(
    tasks: Sequence[str], episodes: int, seed_start: int, video_episodes: int
) -> list[EvalJob]:
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise ValueError(f"unknown task {unknown[0]!r}; known tasks: {', '.join(TASKS)}")
    return [
        EvalJob(task, seed_start + i, keep_frames=i < video_episodes)
        for task in tasks
        for i in range(episodes)
    ]


def run_jobs(
    jobs: Iterable[EvalJob],
    open_session: SessionOpener,
    protocol: ExecutionProtocol,
    envs: dict[str, Any] | None = None,
    proprioception: str = "pose",
) -> Iterator[tuple[EvalJob, EpisodeOutcome]]:
    """Run jobs one after another in this process, one env per task, whose state holds what
    `proprioception` names (the policy's; `env.proprioception_for`). Pass `envs` to keep the
    environments across calls (the caller closes them); else they are closed at the end.
    A server error (after the client's retries) raises `EpisodeFailed` naming the episode."""
    owned = envs is None
    envs = {} if envs is None else envs
    try:
        for job in jobs:
            if job.task not in envs:
                envs[job.task] = make_env(job.task, proprioception=proprioception)
            try:
                with open_session(TASKS[job.task].instruction, job.seed) as session:
                    outcome = run_episode(
                        job.task,
                        job.seed,
                        session,
                        protocol,
                        env=envs[job.task],
                        keep_frames=job.keep_frames,
                    )
            except PolicyServerError as error:
                raise EpisodeFailed(job.task, job.seed, str(error)) from error
            yield job, outcome
    finally:
        if owned:
            for env in envs.values():
                env.close()


def expert_reference(
    tasks: Sequence[str], episodes: int, seed_start: int
) -> dict[str, list[EpisodeResult]]:
    """The scripted expert on the same seeds (closed-loop, every step): the upper reference."""
    return {
        task: [run_expert_episode(task, seed_start + i).result for i in range(episodes)]
        for task in tasks
    }


def write_outputs(
    out: Path,
    outcomes: dict[str, list[EpisodeOutcome]],
    reference: dict[str, dict[str, list[EpisodeResult]]],
    run: dict[str, Any],
    plots: bool = True,
    rerun: Path | None = None,
) -> dict[str, Any]:
    """results.json, videos/TASK_seedS.mp4 for kept episodes, plots/TASK_seedS.png for all,
    the rerun recording at `rerun` if given, and index.html tying them together."""
    out.mkdir(parents=True, exist_ok=True)
    results = build_results(outcomes, reference, run)
    write_results(results, out / "results.json")
    media: dict[tuple[str, int], EpisodeMedia] = {}
    for task, items in outcomes.items():
        for outcome in items:
            media[(task, outcome.result.seed)] = _write_media(out, task, outcome, plots)
    if rerun is not None:
        write_rerun(rerun, outcomes, progress=True)
    rerun_file = None if rerun is None else os.path.relpath(rerun, out)
    write_report(out, results, media, rerun_file)
    return results


def _write_media(out: Path, task: str, outcome: EpisodeOutcome, plots: bool) -> EpisodeMedia:
    """The episode's video (if its frames were kept) and coordinate plot, named TASK_seedS."""
    name = f"{task}_seed{outcome.result.seed}"
    video = plot = None
    if outcome.frames:
        (out / "videos").mkdir(exist_ok=True)
        m_total = TASKS[task].num_milestones
        frames = (
            compose_frame(f[:, : f.shape[1] // 2], f[:, f.shape[1] // 2 :], m, m_total)
            for f, m in zip(outcome.frames, outcome.milestones, strict=True)
        )
        video = f"videos/{name}.mp4"
        write_mp4(out / video, frames)
    if plots:
        (out / "plots").mkdir(exist_ok=True)
        plot = f"plots/{name}.png"
        plot_coordinates(outcome, out / plot, name)
    return EpisodeMedia(video, plot)


def collect(
    finished: Iterable[tuple[EvalJob, EpisodeOutcome]], total: int, progress: bool
) -> tuple[dict[str, list[EpisodeOutcome]], float]:
    """Gather outcomes by task with a progress bar; returns them and the wall time."""
    start = time.perf_counter()
    outcomes: dict[str, list[EpisodeOutcome]] = {}
    successes = 0
    with tqdm(
        finished, total=total, desc="eval", unit="episode", disable=not progress, dynamic_ncols=True
    ) as bar:
        for job, outcome in bar:
            outcomes.setdefault(job.task, []).append(outcome)
            successes += outcome.result.success
            bar.set_postfix(success=f"{successes}/{sum(map(len, outcomes.values()))}")
    return outcomes, time.perf_counter() - start
