"""Inference precisions: bf16 and int8 change the arithmetic, not the interface or the memory."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from taskanchor.policy import PolicyInput, load_policy
from taskanchor.policy import precision as precision_module
from taskanchor.policy.precision import PrecisionError, with_precision


def _three_calls(policy) -> tuple[np.ndarray, list[float], object]:
    rng = np.random.default_rng(3)
    memory, chunks, coordinates = policy.new_memory(), [], []
    for step in range(3):
        cameras = policy.metadata.cameras
        images = {c.name: rng.integers(0, 256, (c.height, c.width, 3), np.uint8) for c in cameras}
        request = PolicyInput(
            images=images,
            state=np.array([0.0, -0.2, 0.18, 0.0, 0.04], np.float32),
            instruction=policy.metadata.instructions[0],
            memory=memory,
            noise_seed=step,
        )
        (out,) = policy.act_batch([request])
        memory = out.memory
        chunks.append(out.actions)
        coordinates.append(out.coordinate)
    return np.stack(chunks), coordinates, memory


@pytest.mark.parametrize(("precision", "mm"), [("int8", 30.0), ("bf16", 10.0)])
def test_a_lower_precision_stays_near_fp32_and_keeps_an_fp32_memory(precision, mm):
    if precision == "bf16" and not precision_module.bf16_supported(torch.device("cpu")):
        pytest.skip("this CPU has no bfloat16 units")
    reference, ref_coordinates, _ = _three_calls(load_policy("default"))
    chunks, coordinates, memory = _three_calls(with_precision(load_policy("default"), precision))
    distance = np.linalg.norm(chunks[..., :3] - reference[..., :3], axis=-1)
    assert 0 < distance.max() < mm / 1000  # different arithmetic, the same behaviour
    np.testing.assert_allclose(coordinates, ref_coordinates, atol=0.02)
    assert memory.s1.dtype == torch.float32 and memory.num_frames == 3


def test_an_unknown_precision_is_refused():
    with pytest.raises(PrecisionError, match="fp32, bf16, int8"):
        with_precision(load_policy("default"), "fp8")


def test_bf16_without_bfloat16_units_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(precision_module, "bf16_supported", lambda device: False)
    with pytest.raises(PrecisionError, match="no bfloat16 support; use fp32"):
        with_precision(load_policy("default"), "bf16")
