import pytest
import torch

from taskanchor.adapter import HistoryBatch, MemoryBank, RunningSums, preset


def episode_tokens(config, steps: int, dtype, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.randn(steps, 1, config.layout.num_tokens, config.d_b, generator=generator).to(
        dtype
    )


def run_both_paths(adapter, frames):
    """Step the serving and the reference memory through an episode; yield both outputs."""
    serving, reference = adapter.empty_memory(serving=True), adapter.empty_memory(serving=False)
    for X in frames:
        out_s, (serving,) = adapter.step(X, [serving])
        out_r, (reference,) = adapter.step(X, [reference])
        yield out_s, out_r, serving, reference


@torch.no_grad()
def test_serving_path_equals_reference_for_200_steps_in_float64(make_adapter, config):
    adapter = make_adapter(config, torch.float64)
    sizes = set()
    for out_s, out_r, serving, _ in run_both_paths(
        adapter, episode_tokens(config, 200, torch.float64)
    ):
        assert (out_s.dX - out_r.dX).abs().max() < 1e-9
        assert (out_s.p - out_r.p).abs().max() < 1e-9
        sizes.add((serving.nbytes, tuple(serving.s1.shape)))
    assert serving.num_frames == 200
    assert len(sizes) == 1  # the serving state does not grow with the episode


@torch.no_grad()
def test_serving_path_equals_reference_for_200_steps_in_float32(make_adapter, config):
    adapter = make_adapter(config, torch.float32)
    for out_s, out_r, _, _ in run_both_paths(adapter, episode_tokens(config, 200, torch.float32)):
        assert (out_s.dX - out_r.dX).abs().max() <= 1e-4 * out_r.dX.abs().max()
        assert (out_s.p - out_r.p).abs().max() <= 1e-4 * out_r.p.abs().max()


@torch.no_grad()
def test_paper_size_pi05_serving_equals_reference(make_adapter):
    adapter = make_adapter(preset("pi05"), torch.float32)
    frames = episode_tokens(preset("pi05"), 4, torch.float32)
    for out_s, out_r, _, _ in run_both_paths(adapter, frames):
        assert (out_s.dX - out_r.dX).abs().max() <= 1e-4 * out_r.dX.abs().max()
        assert (out_s.p - out_r.p).abs().max() <= 1e-4


@torch.no_grad()
def test_memory_actually_changes_the_outputs(make_adapter, config):
    adapter = make_adapter(config, torch.float64)
    outs = [
        out_s for out_s, *_ in run_both_paths(adapter, episode_tokens(config, 3, torch.float64))
    ]
    X = episode_tokens(config, 1, torch.float64, seed=9)[0]
    after, _ = adapter.step(X, [adapter.empty_memory()])
    later, _ = adapter.step(X, [_memory_after(adapter, episode_tokens(config, 3, torch.float64))])
    assert (after.dX - later.dX).abs().max() > 1e-3
    assert (after.p - later.p).abs().max() > 1e-6
    assert len(outs) == 3


def _memory_after(adapter, frames):
    memory = adapter.empty_memory()
    for X in frames:
        _, (memory,) = adapter.step(X, [memory])
    return memory


@torch.no_grad()
@pytest.mark.parametrize("serving", [True, False])
def test_current_frame_is_never_in_its_own_history(make_adapter, config, serving):
    adapter = make_adapter(config, torch.float64)
    frames = episode_tokens(config, 5, torch.float64)
    memory = adapter.empty_memory(serving)
    for X in frames[:4]:
        _, (memory,) = adapter.step(X, [memory])
    out_a, (next_a,) = adapter.step(frames[4], [memory])
    out_b, (next_b,) = adapter.step(frames[4] * 3.0 + 1.0, [memory])
    # The step's own frame only enters the memory it returns, never its own readout's memory:
    reference = adapter(frames[4], _history(adapter, frames[:4]))
    assert torch.allclose(out_a.p, reference.p, atol=1e-12)
    assert torch.allclose(out_a.dX, reference.dX, atol=1e-12)
    assert memory.num_frames == 4 and next_a.num_frames == 5
    probe = episode_tokens(config, 1, torch.float64, seed=5)[0]
    after_a, _ = adapter.step(probe, [next_a])
    after_b, _ = adapter.step(probe, [next_b])
    assert (after_a.p - after_b.p).abs().max() > 1e-9  # ... and it is there for the next step
    assert not torch.allclose(out_a.dX, out_b.dX)


def _history(adapter, frames) -> HistoryBatch:
    bank = MemoryBank(tuple(adapter.compress(X)[0] for X in frames))
    return HistoryBatch.from_banks(
        [bank], adapter.config.tokens_per_frame, adapter.config.d_b, frames[0]
    )


@torch.no_grad()
def test_a_new_episode_starts_from_an_empty_memory(make_adapter, config):
    adapter = make_adapter(config, torch.float64)
    frames = episode_tokens(config, 6, torch.float64)
    first, _ = adapter.step(frames[0], [adapter.empty_memory()])
    memory = _memory_after(adapter, frames)
    reset = adapter.empty_memory()
    assert memory.num_frames == 6 and reset.num_frames == 0 and reset.tokens == 0
    again, _ = adapter.step(frames[0], [reset])
    assert torch.equal(first.p, again.p) and torch.equal(first.dX, again.dX)


@torch.no_grad()
def test_forward_calls_never_change_parameters_or_buffers(make_adapter, config):
    adapter = make_adapter(config, torch.float32)
    before = {k: v.clone() for k, v in adapter.state_dict(keep_vars=False).items()}
    before_buffers = {k: v.clone() for k, v in adapter.named_buffers()}
    for serving in (True, False):
        memory = adapter.empty_memory(serving)
        for X in episode_tokens(config, 12, torch.float32):
            _, (memory,) = adapter.step(X, [memory])
    for k, v in adapter.state_dict().items():
        assert torch.equal(v, before[k]), k
    for k, v in adapter.named_buffers():
        assert torch.equal(v, before_buffers[k]), k


def test_training_gradients_flow_through_the_fast_weight_construction(make_adapter, config):
    adapter = make_adapter(config, torch.float64).train()
    frames = episode_tokens(config, 4, torch.float64)
    history = _history(adapter, frames[:3])
    out = adapter(frames[3], history)
    (out.p.sum() + out.X_tilde.pow(2).mean()).backward()
    block = adapter.blocks[0]
    for name, parameter in {
        "W1": block.W1,
        "W2": block.W2,
        "W_K": block.W_K.weight,  # K and V reach the output only through the fast weights
        "W_V": block.W_V.weight,
        "q_p": adapter.q_p,
        "W_p": adapter.W_p.weight,
        "P_out": adapter.P_out.weight,
        "eta": adapter.eta,
    }.items():
        assert parameter.grad is not None and parameter.grad.abs().max() > 0, name


@torch.no_grad()
@pytest.mark.parametrize("serving", [True, False])
def test_batched_forward_over_uneven_histories_equals_per_session(
    make_adapter, small_config, serving
):
    config = small_config(d_b=32)
    adapter = make_adapter(config, torch.float32)
    lengths = [0, 1, 7, 50]
    memories = [
        _memory_after_kind(adapter, episode_tokens(config, n, torch.float32, seed=n), serving)
        for n in lengths
    ]
    X = torch.cat([episode_tokens(config, 1, torch.float32, seed=100 + i)[0] for i in range(4)])
    batched, updated = adapter.step(X, memories)
    for i, memory in enumerate(memories):
        alone, (after,) = adapter.step(X[i : i + 1], [memory])
        assert (batched.dX[i] - alone.dX[0]).abs().max() < 1e-5
        assert (batched.p[i] - alone.p[0]).abs().max() < 1e-5
        assert updated[i].num_frames == lengths[i] + 1 == after.num_frames


def _memory_after_kind(adapter, frames, serving):
    memory = adapter.empty_memory(serving)
    for X in frames:
        _, (memory,) = adapter.step(X, [memory])
    return memory


def test_running_sums_round_trip_through_bytes(make_adapter, config):
    adapter = make_adapter(config, torch.float32)
    memory = _memory_after(adapter, episode_tokens(config, 3, torch.float32))
    restored = RunningSums.from_bytes(memory.to_bytes())
    assert torch.equal(restored.s1, memory.s1) and torch.equal(restored.s2, memory.s2)
    assert (restored.tokens, restored.frames) == (memory.tokens, memory.frames)
    with pytest.raises(ValueError, match="truncated"):
        RunningSums.from_bytes(memory.to_bytes()[:4])


def test_serving_state_is_2_mib_at_paper_size():
    memory = RunningSums.empty(preset("pi05"))
    assert memory.s1.numel() + memory.s2.numel() == 8 * 2 * 8 * 64 * 64 == 524_288
    assert memory.nbytes == 2 * 1024 * 1024


def test_mixed_memory_kinds_are_refused(make_adapter, config):
    adapter = make_adapter(config, torch.float32)
    X = episode_tokens(config, 1, torch.float32)[0].expand(2, -1, -1)
    with pytest.raises(TypeError, match="all MemoryBank or all RunningSums"):
        adapter.step(X, [MemoryBank(), adapter.empty_memory()])


@torch.no_grad()
def test_teacher_forced_episodes_equal_the_reference_path_step_by_step(make_adapter, config):
    adapter = make_adapter(config, torch.float64)
    lengths = [9, 5]
    episodes = [episode_tokens(config, n, torch.float64, seed=n)[:, 0] for n in lengths]
    frames = torch.zeros(2, 9, config.layout.num_tokens, config.d_b, dtype=torch.float64)
    valid = torch.zeros(2, 9, dtype=torch.bool)
    for i, episode in enumerate(episodes):
        frames[i, : len(episode)], valid[i, : len(episode)] = episode, True
    query = torch.tensor([[0, 4, 8], [1, 2, 4]])
    out = adapter.forward_episodes(frames, valid, query)
    for e, steps in enumerate(query.tolist()):
        for j, k in enumerate(steps):
            bank = MemoryBank(tuple(adapter.compress(episodes[e][i : i + 1])[0] for i in range(k)))
            history = HistoryBatch.from_banks(
                [bank], config.tokens_per_frame, config.d_b, episodes[e][:1]
            )
            reference = adapter(episodes[e][k : k + 1], history)
            row = e * len(steps) + j
            assert (out.dX[row] - reference.dX[0]).abs().max() < 1e-9
            assert (out.p[row] - reference.p[0]).abs().max() < 1e-9
