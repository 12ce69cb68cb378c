import pytest
import torch

from taskanchor.backbone import BackboneConfig
from taskanchor.backbone.action_head import FlowMatchingHead
from taskanchor.backbone.config import RETIRED


def test_an_exact_network_integrates_from_noise_to_the_chunk():
    """With the network's output exact for a fixed chunk a, the Euler sampler lands on a."""
    torch.manual_seed(0)
    head = FlowMatchingHead(BackboneConfig(flow_steps=7))
    chunk, noise = torch.randn(3, 20, 5), torch.randn(3, 20, 5)
    head.network = lambda x, tau, c, m, cond: chunk
    out = head.sample(
        noise, context=torch.zeros(3, 1, 128), context_mask=torch.ones(3, 1, dtype=bool)
    )
    torch.testing.assert_close(out, chunk, atol=1e-5, rtol=1e-5)


def test_the_loss_regresses_the_clean_chunk():
    torch.manual_seed(1)
    chunk = torch.randn(4, 20, 5)
    context, mask = torch.zeros(4, 1, 128), torch.ones(4, 1, dtype=bool)
    head = FlowMatchingHead(BackboneConfig())
    head.network = lambda x, tau, c, m, cond: chunk
    assert head.loss(chunk, context, mask) == 0
    head.network = lambda x, tau, c, m, cond: chunk + 1
    assert head.loss(chunk, context, mask) == 1


@pytest.mark.parametrize(("field", "value"), [("flow_target", "velocity"), ("flow_ensemble", 8)])
def test_a_checkpoint_of_a_retired_experiment_is_refused(field, value):
    data = {**BackboneConfig().to_dict(), field: value}
    with pytest.raises(ValueError, match=f"{field} is retired"):
        BackboneConfig.from_dict(data)
    assert BackboneConfig.from_dict({**data, field: RETIRED[field]}) == BackboneConfig()


def test_more_flow_samples_lower_the_variance_of_the_loss():
    torch.manual_seed(2)
    head = FlowMatchingHead(BackboneConfig())
    chunk = torch.randn(4, 20, 5)
    context, mask = torch.randn(4, 3, 128), torch.ones(4, 3, dtype=bool)

    def spread(samples: int) -> float:
        with torch.no_grad():
            losses = [
                head.loss(chunk, context, mask, torch.Generator().manual_seed(s), samples)
                for s in range(24)
            ]
        return float(torch.stack(losses).std())

    assert spread(8) < 0.6 * spread(1)


def test_flow_samples_must_be_positive():
    head = FlowMatchingHead(BackboneConfig())
    context, mask = torch.zeros(2, 1, 128), torch.ones(2, 1, dtype=bool)
    with pytest.raises(ValueError, match="samples"):
        head.loss(torch.zeros(2, 20, 5), context, mask, samples=0)


def test_the_visual_skip_reads_each_views_global_token_and_nothing_else():
    config = BackboneConfig(visual_skip=True)
    head = FlowMatchingHead(config)
    per_view = config.layout.tokens_per_view
    X = torch.randn(2, config.layout.num_tokens, config.d_b)
    condition = head.condition(X)
    assert condition.shape == (2, config.d_model)
    grid_changed = X.clone()
    grid_changed[:, 1:per_view] += 1.0  # the first view's spatial grid
    torch.testing.assert_close(head.condition(grid_changed), condition)
    wrist_global = X.clone()
    wrist_global[:, per_view] += 1.0  # the second view's global token
    assert (head.condition(wrist_global) - condition).abs().max() > 1e-3
    assert FlowMatchingHead(BackboneConfig()).condition(X) is None


def test_the_condition_moves_every_query_of_the_chunk():
    torch.manual_seed(1)
    head = FlowMatchingHead(BackboneConfig(visual_skip=True, flow_steps=2)).eval()
    context, mask = torch.randn(1, 3, 128), torch.ones(1, 3, dtype=bool)
    noise = torch.randn(1, 20, 5)
    with torch.no_grad():
        plain = head.sample(noise, context, mask)
        conditioned = head.sample(noise, context, mask, torch.randn(1, 128))
    assert ((conditioned - plain).abs().amax(dim=-1) > 1e-4).all()  # each of the 20 steps


def test_the_loss_is_the_mean_of_the_per_chunk_errors_at_its_draws():
    torch.manual_seed(4)
    head = FlowMatchingHead(BackboneConfig())
    chunk, context = torch.randn(3, 20, 5), torch.randn(3, 2, 128)
    mask = torch.ones(3, 2, dtype=torch.bool)
    loss = head.loss(chunk, context, mask, torch.Generator().manual_seed(9))
    draws = torch.Generator().manual_seed(9)
    noise, tau = torch.randn(chunk.shape, generator=draws), torch.rand(3, generator=draws)
    errors = head.errors(chunk, noise, tau, context, mask)
    assert errors.shape == (3,) and (errors > 0).all()
    torch.testing.assert_close(errors.mean(), loss)
