"""Twin frames: look-alike frames of one episode at neighbouring milestones."""

from __future__ import annotations

import numpy as np
import torch

from taskanchor_train.data import DemoData
from taskanchor_train.twins import twin_frames


def _episode(milestone: list[int]) -> DemoData:
    n = len(milestone)
    return DemoData(
        images=np.zeros((n, 1, 2, 2, 3), np.uint8),
        state=np.zeros((n, 5), np.float32),
        chunks=np.zeros((n, 4, 5), np.float32),
        milestone=np.array(milestone, np.int64),
        coordinate=np.array(milestone, np.float32) / 4,
        offsets=np.array([0, n]),
        episode_task=np.zeros(1, np.int64),
        instructions=("task",),
        cameras=("main",),
        frame_stride=1,
    )


def test_a_scene_seen_again_at_the_next_milestone_is_a_twin_and_a_moving_one_is_not():
    # frames 0-5: the scene moves a step per frame; frames 2 and 4 look alike (the hold and the
    # go of a cue task), frame 4 already one milestone on
    data = _episode([0, 0, 0, 0, 1, 1])
    x = torch.tensor([0.0, 1.0, 2.0, 3.0, 2.05, 5.0])[:, None, None].repeat(1, 3, 2)
    twins = twin_frames(data, x.half(), memory_stride=1)
    assert twins[2] == 4 and twins[4] == 2
    # the others, the last frame before the milestone included, are a step or so from any frame
    # of a neighbouring milestone: another scene
    assert (twins[[0, 1, 3, 5]] == -1).all()
    data.state[4, 0] = 0.01  # the same scene with the gripper 1 cm away: the chunks differ
    assert (twin_frames(data, x.half(), memory_stride=1) == -1).all()


def test_frames_of_the_same_milestone_or_two_apart_are_never_twins():
    data = _episode([0, 0, 2, 2])
    x = torch.zeros(4, 2, 2)
    x[1] = 0.5  # frames 0 and 2, 1 and 3 look the same
    assert (twin_frames(data, x, memory_stride=1) == -1).all()
