"""The next-keypose labels and the auxiliary head's loss."""

from __future__ import annotations

import numpy as np
import torch

from taskanchor.training.keypose import KeyposeHead, keypose_scale, next_keyposes


def _actions(grip: list[float]) -> np.ndarray:
    """Actions whose x is the step index, so a keypose tells which step it came from."""
    actions = np.zeros((len(grip), 5), np.float32)
    actions[:, 0] = np.arange(len(grip))
    actions[:, 4] = grip
    return actions


def test_each_frame_gets_the_pose_where_the_grip_next_changes():
    actions = _actions([0, 0, 1, 1, 1, 0, 0, 0])  # closes at step 2, opens at step 5
    keypose = next_keyposes(actions, np.array([0, 2, 3, 5, 6]))
    np.testing.assert_array_equal(keypose[:4, 0], [2, 2, 5, 5])
    assert np.isnan(keypose[4]).all()  # nothing changes after step 5


def test_a_gripper_closed_from_the_first_step_counts_as_a_change():
    keypose = next_keyposes(_actions([1, 1, 0]), np.array([0, 1]))
    np.testing.assert_array_equal(keypose[:, 0], [0, 2])


def test_the_loss_skips_frames_without_a_keypose_and_falls_when_fitted():
    torch.manual_seed(0)
    context = torch.randn(8, 3, 16)
    keypose = torch.randn(8, 4)
    keypose[::2] = float("nan")
    pose = torch.zeros(8, 4)
    head = KeyposeHead(16, torch.ones(4))
    optimizer = torch.optim.Adam(head.parameters(), lr=1e-2)
    first = float(head.loss(context, keypose, pose).detach())
    for _ in range(200):
        optimizer.zero_grad()
        loss = head.loss(context, keypose, pose)
        loss.backward()
        optimizer.step()
    assert np.isfinite(first) and float(loss.detach()) < 0.1 * first


def test_no_keypose_in_the_batch_gives_a_zero_loss_that_still_backpropagates():
    context = torch.randn(2, 3, 16, requires_grad=True)
    loss = KeyposeHead(16, torch.ones(4)).loss(
        context, torch.full((2, 4), float("nan")), torch.zeros(2, 4)
    )
    loss.backward()
    assert float(loss.detach()) == 0.0 and context.grad is not None


def test_the_scale_is_the_spread_of_the_relative_keypose():
    state = np.zeros((4, 5), np.float32)
    keypose = np.array([[1, 0, 0, 0], [-1, 0, 0, 0], [np.nan] * 4, [1, 0, 0, 0]], np.float32)
    np.testing.assert_allclose(keypose_scale(keypose, state)[0], np.std([1, -1, 1]), rtol=1e-6)
