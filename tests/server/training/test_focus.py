"""Ambiguity of frames for a blind policy, and the focused share of each batch."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from taskanchor.training.batches import Focus, sample_episode_steps, sample_frames
from taskanchor.training.data import DemoData
from taskanchor.training.focus import ambiguity, milestone_changes


def _data(chunks_x: list[list[float]]) -> DemoData:
    """Episodes of one task whose frame t sits at the same pose in every episode; the chunk
    of frame t in episode e moves x by chunks_x[e][t]."""
    episodes, length = len(chunks_x), len(chunks_x[0])
    n = episodes * length
    state = np.zeros((n, 5), np.float32)
    state[:, 1] = np.tile(np.arange(length), episodes) * 0.1  # frame t: y = 0.1 t
    chunks = np.zeros((n, 4, 5), np.float32)
    chunks[..., :5] = state[:, None, :]
    chunks[..., 0] += np.concatenate(chunks_x)[:, None].astype(np.float32)
    return DemoData(
        images=np.zeros((n, 1, 2, 2, 3), np.uint8),
        state=state,
        chunks=chunks,
        keypose=np.full((n, 4), np.nan, np.float32),
        milestone=np.zeros(n, np.int64),
        coordinate=np.zeros(n, np.float32),
        offsets=np.arange(episodes + 1) * length,
        episode_task=np.zeros(episodes, np.int64),
        instructions=("task",),
        cameras=("main",),
        frame_stride=1,
    )


def test_frames_whose_chunk_the_pose_does_not_tell_score_high():
    # frame 0: the same pose in both episodes, opposite motions; later frames agree
    data = _data([[0.2, 0.0, 0.0], [-0.2, 0.0, 0.0]])
    scores = ambiguity(data, neighbours=1)
    np.testing.assert_allclose(scores[[0, 3]], 0.4, rtol=1e-5)
    np.testing.assert_allclose(scores[[1, 2, 4, 5]], 0.0, atol=1e-6)


def test_a_task_with_one_episode_scores_zero_and_bad_arguments_are_refused():
    assert not ambiguity(_data([[0.2, 0.1]])).any()
    with pytest.raises(ValueError, match="neighbours"):
        ambiguity(_data([[0.2, 0.1]]), neighbours=0)
    with pytest.raises(ValueError, match="fraction"):
        Focus(np.ones(2), 1.5)
    with pytest.raises(ValueError, match=">= 0"):
        Focus(-np.ones(2), 0.5)


def test_the_focused_share_follows_the_weights():
    data = _data([[0.2, 0.0, 0.0, 0.0]] * 3)
    weights = np.tile([1.0, 0.0, 0.0, 0.0], 3)  # only first frames
    rng = np.random.default_rng(0)
    frames = sample_frames(rng, data, np.arange(3), 4000, Focus(weights, 0.5))
    share_first = np.mean(frames % 4 == 0)
    assert abs(share_first - (0.5 + 0.5 / 4)) < 0.03  # half by weight, half uniform
    uniform = sample_frames(rng, data, np.arange(3), 4000)
    assert abs(np.mean(uniform % 4 == 0) - 0.25) < 0.03
    steps = sample_episode_steps(rng, data, np.arange(3), 50, 4, 1, Focus(weights, 1.0))
    assert np.all(steps.samples % 4 == 0)


def test_the_frames_whose_chunk_reaches_the_next_milestone_are_marked():
    data = _data([[0.0] * 6, [0.0] * 6])  # chunks of 4 steps, every frame stored
    milestone = np.array([[0, 0, 0, 1, 1, 2], [0, 0, 0, 0, 0, 0]]).reshape(-1)
    data = dataclasses.replace(data, milestone=milestone, coordinate=milestone / 3.0)
    marked = milestone_changes(data)
    # episode 0: frames 0-2 reach milestone 1 within 4 frames, 3-4 reach 2; 5 is the last.
    # episode 1 never changes, and episode 0's end does not leak into it
    np.testing.assert_array_equal(marked, [1, 1, 1, 1, 1, 0] + [0] * 6)
    strided = dataclasses.replace(data, frame_stride=2)  # 4 control steps = 2 stored frames
    np.testing.assert_array_equal(milestone_changes(strided)[:6], [0, 1, 1, 1, 1, 0])
