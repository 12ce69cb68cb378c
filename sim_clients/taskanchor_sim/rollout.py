"""Expert rollouts: the frames a demonstration dataset is recorded from.

    episode = run_expert_episode("PutBackBlock", seed=0, action_noise=0.005)
    episode.frames[t]["action"]   # the expert's clean action at step t (the label)
    episode.result.success

With `action_noise > 0` the executed action is the expert's plus Gaussian noise (DART): the
closed-loop expert sees where the noise took the gripper and corrects, and its clean action is
what is recorded. Noise: `action_noise` metres (standard deviation) on x, y, z and
`YAW_NOISE_PER_METRE * action_noise` radians on yaw; grip is never perturbed, and neither are
the steps where the expert holds still on purpose (cue phases, the scan, the final rest), since
stillness is what those task rules check. The noise stream is seeded from the episode seed, so
a rollout is reproducible.

With `misses > 0` (LiftThreeTimes) an expert that makes misses on purpose drives the arm (a
blind lift before that share of the lifts, drawn from the episode seed) while the clean expert
labels every frame: the labels are what the clean expert would do from where the arm is.
Every frame's `on_plan` says whether the arm executed its label; it is False where the arm
went its own way (a blind lift, a policy's step before a handover), never for DART's noise,
whose labels are the corrections to learn.

`run_present_only_episode` runs the present-only expert (no memory) the same way, noise-free.

`run_handover_episode` lets another policy drive first and hands over to the expert at a given
step (the expert follows the episode from the start, so it knows which stages are done): every
frame carries the expert's label, the policy's steps marked off its plan, and the frames from
the handover on are a demonstration of recovering from where that policy went. `handover_step`
draws an episode's handover from its seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from taskanchor_sim.env import TaskEnv
from taskanchor_sim.experts import make_expert, make_present_only_expert
from taskanchor_sim.metrics import EpisodeResult
from taskanchor_sim.tasks import TASKS

YAW_NOISE_PER_METRE = 5.0  # 1 cm of position noise comes with 0.05 rad of yaw noise
_NOISE_STREAM = 7  # separates the noise generator from the episode's own seed stream
_HANDOVER_STREAM = 11  # separates the handover draws from the episode's own seed streams


@dataclass(frozen=True)
class ExpertEpisode:
    """One expert episode: a frame per control step (observation, label, milestone)."""

    frames: list[dict[str, Any]]
    result: EpisodeResult


def make_env(task: str, image_size: int = 96, proprioception: str = "pose") -> TaskEnv:
    if task not in TASKS:
        raise KeyError(f"unknown task {task!r}; known tasks: {', '.join(TASKS)}")
    env = gym.make(TASKS[task].env_id, image_size=image_size, proprioception=proprioception)
    return env.unwrapped


def run_expert_episode(
    task: str,
    seed: int,
    image_size: int = 96,
    action_noise: float = 0.0,
    *,
    env: TaskEnv | None = None,
    hidden: int | None = None,
    proprioception: str = "pose",
    misses: float = 0.0,
) -> ExpertEpisode:
    """Run the task's expert for one episode and return every frame.

    Each frame is `{"images": {"main", "wrist"}, "state", "action", "milestone",
    "num_milestones", "coordinate", "success", "objects", "on_plan"}`: the observation at step
    t, the expert's clean action for it, the labels of that observation (coordinate =
    milestone / M; objects = `TaskEnv.objects()`, a training target), and whether the arm then
    executed that action. Pass `env` (from `make_env`) to reuse one environment across
    episodes; `hidden` forces the hidden variable; `proprioception` is what the state holds
    (`env.PROPRIOCEPTION`); `misses` is the share of lifts an executing expert leads with a
    blind lift (`MISS_TASKS` only; not together with `action_noise`).
    """
    if action_noise < 0:
        raise ValueError(f"action_noise must be >= 0, got {action_noise}")
    if not 0 <= misses <= 1:
        raise ValueError(f"misses must lie in [0, 1], got {misses}")
    if misses > 0 and action_noise > 0:
        raise ValueError("misses and action_noise do not combine: choose one or the other")
    env, obs, info = _reset(task, seed, image_size, env, hidden, proprioception)
    expert = make_expert(env)
    expert.reset()
    if misses > 0:
        executor = make_expert(env, misses=misses, seed=seed)
        executor.reset()
        return _episode(task, seed, env, obs, info, expert.act, lambda *_: executor.act())
    noise = np.random.default_rng([seed, _NOISE_STREAM])
    scale = np.array([1.0, 1.0, 1.0, YAW_NOISE_PER_METRE, 0.0]) * action_noise

    def execute(action: np.ndarray, _: dict[str, Any]) -> np.ndarray:
        perturb = action_noise > 0 and not expert.holding_still
        executed = action + scale * noise.standard_normal(5) if perturb else action
        return executed.astype(np.float32)

    # DART's noise is no change of plan: the labels are the corrections to learn
    return _episode(task, seed, env, obs, info, expert.act, execute, on_plan=lambda *_: True)


def run_present_only_episode(
    task: str,
    seed: int,
    image_size: int = 96,
    *,
    env: TaskEnv | None = None,
    hidden: int | None = None,
) -> ExpertEpisode:
    """Run the task's present-only expert (no memory, draws seeded by `seed`) for one episode.

    The frames and the result are those of `run_expert_episode`, without action noise.
    """
    env, obs, info = _reset(task, seed, image_size, env, hidden)
    expert = make_present_only_expert(env, seed)
    return _episode(task, seed, env, obs, info, expert.act, lambda action, _: action)


PolicyActions = Callable[[dict[str, Any]], np.ndarray]  # observation -> (n, A) actions to run


def run_handover_episode(
    task: str,
    seed: int,
    policy: PolicyActions,
    handover: int,
    image_size: int = 96,
    *,
    env: TaskEnv | None = None,
) -> ExpertEpisode:
    """`policy` drives for the first `handover` steps, then the expert; every frame is written,
    the policy's own steps labelled with the expert's action there (DAgger).

    `policy(observation)` returns the next actions to execute (a chunk's executed prefix); it is
    called again when they have run. The expert is consulted at every step from the start, so
    its program follows what the policy did (a stage the policy completed is skipped, an object
    it dropped is picked again); its action is every frame's label, and the policy's steps are
    off its plan (`on_plan` False). The result is the whole episode's, so a failure before or
    after the handover counts; a handover past the horizon lets the policy drive it all.
    """
    if handover < 0:
        raise ValueError(f"handover must be >= 0, got {handover}")
    env, obs, info = _reset(task, seed, image_size, env, None)
    expert = make_expert(env)
    expert.reset()
    queued: list[np.ndarray] = []
    steps = 0

    def execute(action: np.ndarray, observation: dict[str, Any]) -> np.ndarray:
        nonlocal steps
        steps += 1
        if steps > handover:
            return action
        if not queued:
            queued.extend(np.asarray(policy(observation), dtype=np.float32))
        return queued.pop(0)

    return _episode(task, seed, env, obs, info, expert.act, execute)


def handover_step(seed: int, max_calls: int, execute: int) -> int:
    """The episode's handover: 1..max_calls (uniform) executed chunks of `execute` actions,
    drawn from its seed so that the same seeds hand over at the same steps."""
    if max_calls < 1:
        raise ValueError(f"max_calls must be >= 1, got {max_calls}")
    calls = np.random.default_rng([seed, _HANDOVER_STREAM]).integers(1, max_calls + 1)
    return int(calls) * execute


def _reset(
    task: str,
    seed: int,
    image_size: int,
    env: TaskEnv | None,
    hidden: int | None,
    proprioception: str = "pose",
) -> tuple[TaskEnv, dict[str, Any], dict[str, Any]]:
    env = env or make_env(task, image_size, proprioception)
    if env.task.name != task:
        raise ValueError(f"env is for {env.task.name}, not {task}")
    options = None if hidden is None else {"hidden": hidden}
    obs, info = env.reset(seed=seed, options=options)
    return env, obs, info


def _same(label: np.ndarray, executed: np.ndarray) -> bool:
    return bool(np.array_equal(label, executed))


def _episode(
    task: str,
    seed: int,
    env: TaskEnv,
    obs: dict[str, Any],
    info: dict[str, Any],
    act: Callable[[], np.ndarray],
    execute: Callable[[np.ndarray, dict[str, Any]], np.ndarray],
    on_plan: Callable[[np.ndarray, np.ndarray], bool] = _same,
) -> ExpertEpisode:
    """Step until the episode ends; each frame: the observation, the clean action (the label),
    the labels of the observation. `execute(action, observation)` returns what is sent to the
    env; `on_plan(label, executed)` whether the arm followed the label (default: the executed
    action is the label)."""
    frames: list[dict[str, Any]] = []
    steps = 0
    while steps < env.task.horizon:
        action = act()
        executed = execute(action, obs)
        frames.append(
            {
                "images": obs["images"],
                "state": obs["state"],
                "action": action,
                "milestone": info["milestone"],
                "num_milestones": info["num_milestones"],
                "coordinate": info["milestone"] / info["num_milestones"],
                "success": info["success"],
                "objects": env.objects(),
                "on_plan": on_plan(action, executed),
            }
        )
        obs, _, terminated, truncated, info = env.step(executed)
        steps += 1
        if terminated or truncated:
            break
    return ExpertEpisode(frames, EpisodeResult.from_info(task, seed, steps, info))
