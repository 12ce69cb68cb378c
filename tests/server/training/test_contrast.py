"""The coordinate contrast: neighbouring milestones' coordinates, and a hinge that makes the
chunk depend on the prompt's coordinate."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from taskanchor.adapter import build_prompt
from taskanchor.backbone import BackboneConfig, SmallVLA
from taskanchor.training.contrast import contrast_losses, milestone_counts, neighbour_coordinates
from taskanchor.training.data import DemoData


def _data(milestones: list[list[int]], counts: list[int]) -> DemoData:
    """One episode per task; task e has counts[e] milestones and passes through milestones[e]."""
    n = sum(len(m) for m in milestones)
    milestone = np.concatenate(milestones).astype(np.int64)
    big_m = np.repeat(counts, [len(m) for m in milestones])
    return DemoData(
        images=np.zeros((n, 1, 2, 2, 3), np.uint8),
        state=np.zeros((n, 5), np.float32),
        chunks=np.zeros((n, 4, 5), np.float32),
        keypose=np.full((n, 4), np.nan, np.float32),
        milestone=milestone,
        coordinate=(milestone / big_m).astype(np.float32),
        offsets=np.cumsum([0] + [len(m) for m in milestones]),
        episode_task=np.arange(len(milestones)),
        instructions=tuple(f"task {e}" for e in range(len(milestones))),
        cameras=("main",),
        frame_stride=1,
    )


def test_each_task_gets_its_milestone_count_and_frames_a_neighbouring_coordinate():
    data = _data([[0, 1, 2, 3], [0, 0, 1], [0, 0]], [4, 2, 1])
    counts = milestone_counts(data)
    assert counts.tolist() == [4, 2, 1]
    frames = np.arange(data.num_frames)
    rngs = [np.random.default_rng(seed) for seed in range(20)]
    draws = [neighbour_coordinates(data, frames, counts, rng) for rng in rngs]
    other = np.stack([d[0] for d in draws])  # (draws, N)
    # the first milestone's neighbour is the next, the last one's the previous; between, both
    np.testing.assert_allclose(other[:, [0, 3]], np.tile([0.25, 0.5], (20, 1)))
    assert set(np.round(other[:, 1], 2)) == {0.0, 0.5}
    assert set(np.round(other[:, 2], 2)) == {0.25, 0.75}
    np.testing.assert_allclose(other[:, 4:7], np.tile([0.5, 0.5, 0.0], (20, 1)))
    # a task of one milestone has no neighbour
    assert draws[0][1].tolist() == [True] * 7 + [False] * 2


def _batch(b: int = 4):
    torch.manual_seed(0)
    vla = SmallVLA(BackboneConfig(fusion_layers=1, head_layers=1))
    X = torch.randn(b, vla.layout.num_tokens, vla.d_b)
    state, chunk = torch.randn(b, 5), torch.randn(b, 20, 5)
    return vla, X, state, chunk


def test_the_action_part_is_the_native_loss_and_one_prompt_twice_costs_the_margin():
    vla, X, state, chunk = _batch()
    prompts = [build_prompt("pick", p) for p in (0.0, 0.25, 0.5, 0.75)]
    valid = torch.tensor([True, True, True, False])
    action, contrast = contrast_losses(
        vla, X, prompts, prompts, state, chunk, valid, 0.05, torch.Generator().manual_seed(3)
    )
    native = vla.action_loss(X, prompts, state, chunk, torch.Generator().manual_seed(3))
    torch.testing.assert_close(action, native)
    torch.testing.assert_close(contrast, torch.tensor(0.05))  # the same prompt: no difference


def test_minimising_the_contrast_makes_the_true_coordinate_explain_the_chunk_better():
    vla, X, state, chunk = _batch()
    prompts = [build_prompt("pick", p) for p in (0.0, 0.25, 0.5, 0.75)]
    others = [build_prompt("pick", p) for p in (0.25, 0.5, 0.75, 0.5)]
    valid = torch.ones(4, dtype=torch.bool)
    optimiser = torch.optim.Adam(vla.parameters(), lr=1e-3)

    def gap() -> float:
        noise, tau = torch.randn(chunk.shape), torch.rand(4)
        with torch.no_grad():
            errors = vla.action_errors(
                torch.cat([X, X]),
                prompts + others,
                torch.cat([state, state]),
                torch.cat([chunk, chunk]),
                torch.cat([noise, noise]),
                torch.cat([tau, tau]),
            )
        return float((errors[4:] - errors[:4]).mean())

    before = gap()
    for _ in range(40):
        _, contrast = contrast_losses(vla, X, prompts, others, state, chunk, valid, 0.5)
        optimiser.zero_grad()
        contrast.backward()
        optimiser.step()
    assert abs(before) < 0.05  # the digits barely matter to an untrained network
    assert gap() > 0.2  # now the wrong coordinate explains the same chunk clearly worse


def test_a_variant_without_the_coordinate_refuses_the_contrast(tmp_path):
    import dataclasses

    from taskanchor.policy import Variant
    from taskanchor.training import QUICK, train

    config = dataclasses.replace(QUICK, contrast_weight=1.0)
    for variant in (Variant.REACTIVE, Variant.VISUAL_ONLY):
        with pytest.raises(ValueError, match="coordinate contrast"):
            train(tmp_path / "no-data", variant, tmp_path / "run", config, progress=False)
