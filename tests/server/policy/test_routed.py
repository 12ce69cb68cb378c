"""A policy set: one checkpoint per instruction behind one `Policy`, each session routed by its
instruction, its memory tagged with its policy through bytes and logged frames."""

import dataclasses
import json

import numpy as np
import pytest
from support.tiny_policy import save_tiny_checkpoint, tiny_observation

from taskanchor.policy import (
    CheckpointError,
    MemoryCodec,
    PolicyInput,
    RoutedPolicy,
    load_checkpoint,
    load_policy,
    step_noise_seed,
    write_policy_set,
)

LIFT, STACK = "lift the block", "stack the blocks"


@pytest.fixture(scope="module")
def policy_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("set")
    save_tiny_checkpoint(root / "lift", instructions=(LIFT,), seed=1)
    save_tiny_checkpoint(root / "stack", instructions=(STACK,), seed=2)
    write_policy_set(root, {"lift": "lift", "stack": root / "stack"})
    return root


def _request(instruction, memory, step, rng):
    observation = tiny_observation(rng)
    return PolicyInput(
        images=observation["images"],
        state=observation["state"],
        instruction=instruction,
        memory=memory,
        noise_seed=step_noise_seed(3, step),
    )


def test_a_mixed_batch_gets_what_each_policy_would_answer_alone(policy_set):
    routed = load_policy(policy_set)
    assert isinstance(routed, RoutedPolicy)
    alone = {n: load_checkpoint(policy_set / n) for n in ("lift", "stack")}
    rng = np.random.default_rng(0)
    memories = [routed.new_memory(), routed.new_memory(), routed.new_memory()]
    own = [alone["lift"].new_memory(), alone["stack"].new_memory(), alone["lift"].new_memory()]
    names, texts = ["lift", "stack", "lift"], [LIFT, STACK, LIFT]
    for step in range(3):
        requests = [_request(t, m, step, rng) for t, m in zip(texts, memories, strict=True)]
        outputs = routed.act_batch(requests)
        for i, (name, request, out) in enumerate(zip(names, requests, outputs, strict=True)):
            (expected,) = alone[name].act_batch([_with(request, own[i])])
            np.testing.assert_allclose(out.actions, expected.actions, rtol=1e-5, atol=1e-6)
            assert out.memory.route == name and out.memory_frames == step + 1
            own[i] = expected.memory
        memories = [out.memory for out in outputs]


def _with(request, memory):
    return dataclasses.replace(request, memory=memory)


def test_the_metadata_lists_every_policy_and_refuses_other_instructions(policy_set):
    routed = load_policy(policy_set)
    meta = routed.metadata
    assert meta.instructions == (LIFT, STACK)
    assert [(p.name, p.instructions) for p in meta.policies] == [
        ("lift", (LIFT,)),
        ("stack", (STACK,)),
    ]
    assert meta.to_dict()["policies"][1]["instructions"] == [STACK]
    with pytest.raises(ValueError, match="no policy of this set takes 'sweep the floor'"):
        routed.check_instruction("sweep the floor")


def test_a_memory_keeps_its_policy_through_bytes_and_logged_frames(policy_set):
    routed = load_policy(policy_set)
    assert isinstance(routed, MemoryCodec)
    rng = np.random.default_rng(1)
    memory, snapshot, frames = routed.new_memory(), None, []
    assert routed.memory_from_bytes(routed.memory_to_bytes(memory)).route is None
    for step in range(4):
        (out,) = routed.act_batch([_request(STACK, memory, step, rng)])
        memory = out.memory
        if step == 1:
            snapshot = routed.memory_to_bytes(memory)
        elif step > 1:
            frames.append(out.frame)
    rebuilt = routed.fold_frames(routed.memory_from_bytes(snapshot), frames)
    assert rebuilt.route == "stack" and rebuilt.inner.frames == memory.inner.frames == 4
    # folded in one batch, stepped one frame at a time: equal to float32 rounding
    np.testing.assert_allclose(rebuilt.inner.s1.numpy(), memory.inner.s1.numpy(), rtol=1e-5)
    (a,) = routed.act_batch([_request(STACK, rebuilt, 4, np.random.default_rng(2))])
    (b,) = routed.act_batch([_request(STACK, memory, 4, np.random.default_rng(2))])
    np.testing.assert_allclose(a.actions, b.actions, rtol=1e-4, atol=1e-5)


def test_sets_that_cannot_route_are_refused(policy_set, tmp_path):
    save_tiny_checkpoint(tmp_path / "again", instructions=(LIFT,))
    write_policy_set(tmp_path / "twice", {"lift": policy_set / "lift", "again": tmp_path / "again"})
    with pytest.raises(CheckpointError, match="both take 'lift the block'"):
        load_policy(tmp_path / "twice")
    save_tiny_checkpoint(tmp_path / "wide", state_dim=7, instructions=("other",))
    write_policy_set(tmp_path / "mixed", {"lift": policy_set / "lift", "wide": tmp_path / "wide"})
    with pytest.raises(CheckpointError, match="differ in state_dim"):
        load_policy(tmp_path / "mixed")
    write_policy_set(tmp_path / "missing", {"gone": tmp_path / "nowhere"})
    with pytest.raises(CheckpointError, match=r"no config\.json"):
        load_policy(tmp_path / "missing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "policies.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(CheckpointError, match="not a taskanchor-policy-set v1 file"):
        load_policy(tmp_path / "bad")
