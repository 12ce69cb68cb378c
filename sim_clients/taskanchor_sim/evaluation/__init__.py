"""Evaluating policies on the suite: episodes through the robot-loop runtime, SR / TSR / CSR,
the coordinate's error, videos and coordinate plots; against a server or in-process."""

from taskanchor_sim.evaluation.episode import (
    CallRecord,
    EpisodeOutcome,
    EpisodeTrace,
    run_episode,
)
from taskanchor_sim.evaluation.results import build_results, mean_over_tasks, results_table
from taskanchor_sim.evaluation.runner import (
    EpisodeFailed,
    EvalJob,
    SessionOpener,
    collect,
    expert_reference,
    plan_jobs,
    run_jobs,
    write_outputs,
)

__all__ = [
    "CallRecord",
    "EpisodeFailed",
    "EpisodeOutcome",
    "EpisodeTrace",
    "EvalJob",
    "SessionOpener",
    "build_results",
    "collect",
    "expert_reference",
    "mean_over_tasks",
    "plan_jobs",
    "results_table",
    "run_episode",
    "run_jobs",
    "write_outputs",
]
