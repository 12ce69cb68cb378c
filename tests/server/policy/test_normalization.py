import torch

from taskanchor.policy.normalization import Normalizer


def test_actions_are_relative_to_the_pose_and_round_trip():
    torch.manual_seed(0)
    norm = Normalizer(state_dim=5, action_dim=5, horizon=3, relative_dims=4)
    states = torch.randn(200, 5)
    chunks = states[:, None, :].repeat(1, 3, 1) + 0.1 * torch.randn(200, 3, 5)
    norm.fit(states, chunks)
    # Relative dims: the chunk minus the pose is small; the grip (absolute) keeps its spread.
    assert norm.action_std[:, :4].max() < 0.2 < norm.action_std[:, 4].min()
    encoded = norm.action(chunks[:7], states[:7])
    assert torch.allclose(norm.unnormalize_action(encoded, states[:7]), chunks[:7], atol=1e-5)


def test_holding_still_means_the_same_thing_at_any_pose():
    norm = Normalizer(state_dim=5, action_dim=5, horizon=2, relative_dims=4)
    here, there = torch.zeros(1, 5), torch.tensor([[0.3, -0.2, 0.1, 1.0, 0.0]])
    still_here = here[:, None, :].repeat(1, 2, 1)
    still_there = there[:, None, :].repeat(1, 2, 1)
    assert torch.equal(norm.action(still_here, here), norm.action(still_there, there))
