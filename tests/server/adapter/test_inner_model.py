import torch

from taskanchor.adapter.inner_model import fast_weights, gradient_sums, inner_loss


def test_closed_form_gradient_matches_autograd_in_float64():
    torch.manual_seed(0)
    B, H, N, d = 3, 4, 37, 16
    K = torch.randn(B, H, N, d, dtype=torch.float64)
    V = torch.randn(B, H, N, d, dtype=torch.float64)
    W1 = (torch.randn(H, d, d, dtype=torch.float64) / d**0.5).requires_grad_()
    W2 = (torch.randn(H, d, d, dtype=torch.float64) / d**0.5).requires_grad_()

    S1, S2 = gradient_sums(K, V, W1, W2, torch.ones(B, N, dtype=torch.bool))
    for b in range(B):
        g1, g2 = torch.autograd.grad(inner_loss(K[b : b + 1], V[b : b + 1], W1, W2).sum(), (W1, W2))
        assert (2 / N * S1[b] - g1).abs().max() < 1e-10
        assert (2 / N * S2[b] - g2).abs().max() < 1e-10


def test_padding_tokens_contribute_nothing():
    torch.manual_seed(1)
    H, d = 2, 8
    K, V = (
        torch.randn(1, H, 10, d, dtype=torch.float64),
        torch.randn(1, H, 10, d, dtype=torch.float64),
    )
    W1, W2 = torch.randn(H, d, d, dtype=torch.float64), torch.randn(H, d, d, dtype=torch.float64)
    mask = torch.zeros(1, 10, dtype=torch.bool)
    mask[0, :6] = True
    padded = gradient_sums(K, V, W1, W2, mask)
    real = gradient_sums(K[:, :, :6], V[:, :, :6], W1, W2, torch.ones(1, 6, dtype=torch.bool))
    for a, b in zip(padded, real, strict=True):
        assert torch.allclose(a, b, atol=1e-12)


def test_empty_memory_uses_the_slow_weights_exactly():
    W = torch.randn(4, 8, 8)
    S = torch.randn(2, 4, 8, 8)  # ignored: N = 0
    out = fast_weights(W, S, torch.tensor([0, 0]), torch.tensor(1.0))
    assert torch.equal(out, W.expand(2, -1, -1, -1))


def test_step_is_normalized_and_moves_against_the_gradient():
    torch.manual_seed(2)
    W = torch.randn(1, 8, 8)
    S = torch.randn(1, 1, 8, 8) * 1e3  # a huge gradient still moves W by at most eta
    eta = torch.tensor(0.5)
    step = W - fast_weights(W, S, torch.tensor([4]), eta)
    assert torch.linalg.matrix_norm(step[0, 0]) <= 0.5 + 1e-6
    assert (step * S).sum() > 0
