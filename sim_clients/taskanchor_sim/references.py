"""Reference rows for an evaluation: what a policy without memory reaches on the same seeds.

`present_only_reference` runs the present-only expert (`experts/present_only.py`): the
scripted experts' skills with no memory of the episode, drawing at every aliased moment. Its
success rate is each task's chance level, measured (ANALYSIS.md derives it); a policy that
scores no higher has not used its memory. The scripted expert itself, the upper reference, is
`evaluation.runner.expert_reference`.
"""

from __future__ import annotations

from collections.abc import Sequence

from taskanchor_sim.metrics import EpisodeResult
from taskanchor_sim.rollout import make_env, run_present_only_episode


def present_only_reference(
    tasks: Sequence[str], episodes: int, seed_start: int
) -> dict[str, list[EpisodeResult]]:
    """The present-only expert on seeds `seed_start .. seed_start + episodes - 1` of each task."""
    results: dict[str, list[EpisodeResult]] = {}
    for task in tasks:
        env = make_env(task)
        try:
            seeds = range(seed_start, seed_start + episodes)
            results[task] = [run_present_only_episode(task, s, env=env).result for s in seeds]
        finally:
            env.close()
    return results
