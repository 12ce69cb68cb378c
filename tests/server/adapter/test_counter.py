"""The milestone counter: the count a session's memory carries, through step, fold and bytes."""

import pytest
import torch

from taskanchor.adapter import (
    AdapterConfig,
    CounterConfig,
    MemoryBank,
    RunningSums,
    TaskAnchorAdapter,
)

M = 4  # milestones


def counted_adapter(small_config, make_adapter, calls: int = 3) -> TaskAnchorAdapter:
    adapter = make_adapter(
        small_config(counter=CounterConfig(milestones=M, calls=calls)), torch.float32
    )
    # Random weights fire on about half the calls: a count that both rises and holds.
    torch.nn.init.normal_(adapter.counter.net[-1].weight, std=1.0)
    return adapter


def episode(config: AdapterConfig, steps: int, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.randn(steps, 1, config.layout.num_tokens, config.d_b, generator=generator)


def run(adapter, frames, serving: bool):
    """Step one session through `frames`: its outputs, the logged frames and its memory."""
    memory = adapter.empty_memory(serving)
    outputs, logged = [], []
    for X in frames:
        out, (memory,), frame = adapter.step_with_frames(X, [memory])
        outputs.append(out)
        logged.append(frame[0])
    return outputs, torch.stack(logged), memory


@pytest.mark.parametrize("serving", [True, False])
@torch.no_grad()
def test_the_count_is_the_number_of_windows_that_fire(small_config, make_adapter, serving):
    adapter = counted_adapter(small_config, make_adapter)
    outputs, logged, memory = run(adapter, episode(adapter.config, 30), serving)
    fired = (adapter.counter.logits(adapter.counter.episode_windows(logged)) > 0).long()
    counts = torch.cat((torch.zeros(1, dtype=torch.long), fired.cumsum(0)))  # call 0 never fires
    assert 0 < int(counts[-1]) < 29, "the test needs a count that both rises and holds"
    assert memory.counter.count == int(counts[-1])
    expected = [min(int(c), M - 1) / M for c in counts]
    assert [float(o.p) for o in outputs] == pytest.approx(expected)


@torch.no_grad()
def test_the_window_repeats_the_first_frame_before_the_episode_has_enough_calls(
    small_config, make_adapter
):
    adapter = counted_adapter(small_config, make_adapter, calls=4)
    _, logged, _ = run(adapter, episode(adapter.config, 5), serving=True)
    windows = adapter.counter.episode_windows(logged)
    assert windows.shape == (4, 4, *logged.shape[1:])
    assert torch.equal(windows[0], logged[[0, 0, 0, 1]])
    assert torch.equal(windows[1], logged[[0, 0, 1, 2]])
    assert torch.equal(windows[3], logged[[1, 2, 3, 4]])


@pytest.mark.parametrize("serving", [True, False])
@torch.no_grad()
def test_a_replica_refolds_the_count_and_the_memory_from_the_logged_frames(
    small_config, make_adapter, serving
):
    adapter = counted_adapter(small_config, make_adapter)
    frames = episode(adapter.config, 20)
    _, logged, stepped = run(adapter, frames, serving)
    halfway = run(adapter, frames[:8], serving)[2]
    refolded = adapter.fold(halfway, logged[8:])
    assert refolded.counter.count == stepped.counter.count
    assert all(
        torch.equal(a, b)
        for a, b in zip(refolded.counter.recent, stepped.counter.recent, strict=True)
    )
    out_stepped, _ = adapter.step(frames[0], [stepped])
    out_refolded, _ = adapter.step(frames[0], [refolded])
    torch.testing.assert_close(out_refolded.X_tilde, out_stepped.X_tilde)
    assert float(out_refolded.p) == float(out_stepped.p)


@pytest.mark.parametrize("kind", [RunningSums, MemoryBank])
@torch.no_grad()
def test_the_count_survives_a_round_trip_through_bytes(small_config, make_adapter, kind):
    adapter = counted_adapter(small_config, make_adapter)
    _, _, memory = run(adapter, episode(adapter.config, 12), serving=kind is RunningSums)
    restored = kind.from_bytes(memory.to_bytes())
    assert restored.counter.count == memory.counter.count > 0
    assert len(restored.counter.recent) == 2
    assert all(
        torch.equal(a, b)
        for a, b in zip(restored.counter.recent, memory.counter.recent, strict=True)
    )


@torch.no_grad()
def test_the_memory_keeps_the_main_views_frames_with_or_without_a_counter(
    small_config, make_adapter
):
    plain = make_adapter(small_config(), torch.float32)
    counted = counted_adapter(small_config, make_adapter)
    counted.load_state_dict(plain.state_dict(), strict=False)  # the same adapter, plus a counter
    frames = episode(plain.config, 10)
    plain_out, plain_logged, plain_memory = run(plain, frames, serving=True)
    counted_out, counted_logged, counted_memory = run(counted, frames, serving=True)
    views, s = plain.config.layout.num_views, plain.config.tokens_per_frame
    assert plain_logged.shape[1] == s and counted_logged.shape[1] == views * s
    torch.testing.assert_close(counted.memory_frames(counted_logged), plain_logged)
    torch.testing.assert_close(counted_memory.s1, plain_memory.s1)
    torch.testing.assert_close(counted_out[-1].X_tilde, plain_out[-1].X_tilde)


def test_an_adapter_without_a_counter_has_none_of_its_weights(small_config):
    plain = TaskAnchorAdapter(small_config())
    counted = TaskAnchorAdapter(small_config(counter=CounterConfig(milestones=M)))
    extra = counted.state_dict().keys() - plain.state_dict().keys()
    assert extra and all(k.startswith("counter.") for k in extra)
    assert plain.state_dict().keys() <= counted.state_dict().keys()


def test_the_counter_config_round_trips_and_refuses_bad_values(small_config):
    config = small_config(counter=CounterConfig(milestones=M, calls=3, hidden=16))
    assert AdapterConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="at least two calls"):
        CounterConfig(milestones=M, calls=1)
    with pytest.raises(ValueError, match="M >= 2"):
        CounterConfig(milestones=1)
