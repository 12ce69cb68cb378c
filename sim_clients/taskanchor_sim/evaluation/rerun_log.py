"""`taskanchor-sim eval --rerun FILE.rrd`: the evaluation's episodes as one rerun recording.

Needs the `rerun` extra (`pip install 'taskanchor-sim[rerun]'`, rerun-sdk); open the file with
`rerun FILE.rrd`. Every episode is a subtree `TASK/seed_S/` on the `step` timeline (the
control tick), holding:

    camera/main, camera/wrist   Image per tick (JPEG), for the episodes whose frames were kept
                                (the first --video-episodes of each task, as for the videos)
    state                       Scalars per tick: the gripper's x, y, z, yaw, opening
    action                      Scalars per tick: the action executed at that tick
    action_chunk                Tensor (horizon, action) per policy call: the whole chunk
    coordinate/p                Scalars per policy call: the predicted task-state coordinate
    coordinate/p_star           Scalars per tick: the ground truth p* = m / M
    stages                      TextLog: each stage completed, and how the episode ended
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from taskanchor_sim.evaluation.episode import EpisodeOutcome, EpisodeTrace
from taskanchor_sim.tasks import TASKS, TaskSpec

APPLICATION_ID = "taskanchor-eval"
TIMELINE = "step"
JPEG_QUALITY = 90  # about 4 KB per 96 px frame instead of 27 KB raw
STATE_NAMES = ("x", "y", "z", "yaw", "opening")
ACTION_NAMES = ("x", "y", "z", "yaw", "grip")


class RerunMissing(Exception):
    """The rerun extra is not installed."""


def require_rerun() -> Any:
    """The rerun module, or `RerunMissing` saying how to install it."""
    try:
        import rerun
    except ImportError as error:
        raise RerunMissing(
            "--rerun needs the rerun extra (rerun-sdk is missing): "
            "pip install 'taskanchor-sim[rerun]'"
        ) from error
    return rerun


def episode_path(task: str, seed: int) -> str:
    return f"{task}/seed_{seed}"


def write_rerun(
    path: Path, outcomes: Mapping[str, Sequence[EpisodeOutcome]], progress: bool = False
) -> int:
    """Log every episode of `outcomes` into the recording at `path`; returns the episode count."""
    rr = require_rerun()
    path.parent.mkdir(parents=True, exist_ok=True)
    recording = rr.RecordingStream(APPLICATION_ID)
    recording.save(path)
    episodes = [(task, o) for task, items in outcomes.items() for o in items]
    for task, outcome in tqdm(episodes, desc="rerun", unit="episode", disable=not progress):
        _log_episode(rr, recording, task, outcome)
    recording.flush()
    recording.disconnect()  # closes the file sink, writing the footer
    return len(episodes)


def _log_episode(rr: Any, recording: Any, task: str, outcome: EpisodeOutcome) -> None:
    if outcome.trace is None:
        raise ValueError(f"{task} seed {outcome.result.seed}: the outcome has no trace to log")
    root = episode_path(task, outcome.result.seed)
    _log_series_names(rr, recording, root, outcome.trace)
    _log_ticks(rr, recording, root, TASKS[task], outcome)
    _log_calls(rr, recording, root, outcome)
    recording.set_time(TIMELINE, sequence=len(outcome.trace.states) - 1)
    recording.log(f"{root}/stages", _ending(rr, outcome))


def _log_series_names(rr: Any, recording: Any, root: str, trace: EpisodeTrace) -> None:
    """Static legends, so the viewer's plots say which line is which."""
    states, actions = _names(STATE_NAMES, trace.states), _names(ACTION_NAMES, trace.actions)
    recording.log(f"{root}/state", rr.SeriesLines(names=states), static=True)
    recording.log(f"{root}/action", rr.SeriesLines(names=actions), static=True)
    recording.log(f"{root}/coordinate/p", rr.SeriesPoints(names="p (predicted)"), static=True)
    recording.log(f"{root}/coordinate/p_star", rr.SeriesLines(names="p* (truth)"), static=True)


def _log_ticks(rr: Any, recording: Any, root: str, spec: TaskSpec, outcome: EpisodeOutcome) -> None:
    """Per control tick: state, executed action, p*, the cameras if kept, stages completed."""
    trace = outcome.trace
    for tick, state in enumerate(trace.states):
        recording.set_time(TIMELINE, sequence=tick)
        recording.log(f"{root}/state", rr.Scalars(state))
        p_star = trace.milestones[tick] / spec.num_milestones
        recording.log(f"{root}/coordinate/p_star", rr.Scalars(p_star))
        if tick < len(trace.actions):
            recording.log(f"{root}/action", rr.Scalars(trace.actions[tick]))
        if tick < len(outcome.frames):
            _log_cameras(rr, recording, root, outcome.frames[tick])
        if tick and trace.milestones[tick] > trace.milestones[tick - 1]:
            m = int(trace.milestones[tick])
            done = f"stage {m} / {spec.num_milestones} done: {spec.stage_names[m - 1]}"
            recording.log(f"{root}/stages", rr.TextLog(done, level="INFO"))


def _log_calls(rr: Any, recording: Any, root: str, outcome: EpisodeOutcome) -> None:
    """Per policy call, at its tick: the whole action chunk and the predicted coordinate."""
    for call in outcome.calls:
        recording.set_time(TIMELINE, sequence=call.tick)
        if call.chunk is not None:
            chunk = rr.Tensor(call.chunk, dim_names=("horizon", "action"))
            recording.log(f"{root}/action_chunk", chunk)
        if call.coordinate is not None:
            recording.log(f"{root}/coordinate/p", rr.Scalars(call.coordinate))


def _names(names: Sequence[str], values: np.ndarray) -> list[str]:
    """The series names, or plain indices where a policy's width differs from the gripper's."""
    width = values.shape[1] if values.ndim == 2 else len(names)
    return list(names) if width == len(names) else [str(i) for i in range(width)]


def _log_cameras(rr: Any, recording: Any, root: str, frame: np.ndarray) -> None:
    """A kept frame is main | wrist side by side (`episode._RecordingEnv`)."""
    half = frame.shape[1] // 2
    for name, image in (("main", frame[:, :half]), ("wrist", frame[:, half:])):
        encoded = rr.Image(np.ascontiguousarray(image)).compress(jpeg_quality=JPEG_QUALITY)
        recording.log(f"{root}/camera/{name}", encoded)


def _ending(rr: Any, outcome: EpisodeOutcome) -> Any:
    result = outcome.result
    if result.success:
        return rr.TextLog(f"success in {result.steps} steps", level="INFO")
    reason = result.failure or "horizon reached"
    return rr.TextLog(f"failed after {result.steps} steps: {reason}", level="WARN")
