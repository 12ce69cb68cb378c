"""Which frames a training update looks at. Tasks are drawn uniformly, so long tasks do not
crowd out short ones; then an episode of that task; then frames or replanning steps, uniformly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from taskanchor_train.data import DemoData


@dataclass(frozen=True)
class EpisodeSteps:
    """Replanning steps of E episodes, for the adapter's teacher-forced forward.

    frames: (E, K) frame index of step k (0 where invalid)   valid: (E, K)
    query: (E, Q) supervised steps   samples: (E * Q,) frame index of each supervised step
    episodes: (E,) episode ids
    """

    frames: np.ndarray
    valid: np.ndarray
    query: np.ndarray
    samples: np.ndarray
    episodes: np.ndarray


def _episodes(rng: np.random.Generator, data: DemoData, pool: np.ndarray, n: int) -> np.ndarray:
    tasks = np.unique(data.episode_task[pool])
    chosen = rng.choice(tasks, size=n)
    return np.array([rng.choice(pool[data.episode_task[pool] == t]) for t in chosen])


def sample_frames(
    rng: np.random.Generator,
    data: DemoData,
    pool: np.ndarray,
    n: int,
) -> np.ndarray:
    """n frame indices: task uniform, then episode, then frame.  pool: episode ids to draw from"""
    episodes = _episodes(rng, data, pool, n)
    starts, lengths = data.offsets[episodes], data.offsets[episodes + 1] - data.offsets[episodes]
    return starts + (rng.random(n) * lengths).astype(np.int64)


def sample_episode_steps(
    rng: np.random.Generator,
    data: DemoData,
    pool: np.ndarray,
    num_episodes: int,
    queries: int,
    memory_stride: int,
) -> EpisodeSteps:
    """Steps from the episode's first frame at the memory stride (frames a replanning stride
    apart), as the server sees them; `queries` random steps of each episode are supervised.
    Steps start at frame 0 as served: a random start blurs the time the memory tells by up to
    a stride, and the policy then left the hold of the cue tasks early (docs/research.md)."""
    episodes = _episodes(rng, data, pool, num_episodes)
    steps = [np.arange(data.offsets[e], data.offsets[e + 1], memory_stride) for e in episodes]
    longest = max(len(s) for s in steps)
    frames = np.zeros((num_episodes, longest), np.int64)
    valid = np.zeros((num_episodes, longest), bool)
    query = np.zeros((num_episodes, queries), np.int64)
    for i, s in enumerate(steps):
        frames[i, : len(s)], valid[i, : len(s)] = s, True
        query[i] = rng.integers(len(s), size=queries)
    samples = frames[np.arange(num_episodes)[:, None], query].reshape(-1)
    return EpisodeSteps(frames, valid, query, samples, episodes)
