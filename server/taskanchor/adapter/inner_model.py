"""The inner model of a CA-TTT block and its one normalized gradient step.

Per head, the inner model is a gated MLP with slow weights W1, W2 (d x d each):

    g(x) = (x W1) * SiLU(x W2)

Its loss over the N memory tokens is L = (1/N) sum_j ||g(K_j) - V_j||^2. With A = K W1,
B = K W2, s = sigmoid(B), G = B * s and E = A * G - V, the gradient at the slow init is

    grad_W1 = (2/N) K^T (E * G)
    grad_W2 = (2/N) K^T (E * A * s * (1 + B * (1 - s)))

Both are sums over memory tokens of terms that depend only on that token and the slow
weights. `gradient_sums` returns the unscaled sums S1, S2; `fast_weights` applies 2/N and the
normalized step  W^_i = W_i - eta * grad_i / (||grad_i||_F + 1).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def inner_forward(x: torch.Tensor, W1: torch.Tensor, W2: torch.Tensor) -> torch.Tensor:
    """g(x) = (x W1) * SiLU(x W2).   x: (B, H, n, d)   W1, W2: (H, d, d) or (B, H, d, d)"""
    return (x @ W1) * F.silu(x @ W2)


def inner_loss(
    K: torch.Tensor, V: torch.Tensor, W1: torch.Tensor, W2: torch.Tensor
) -> torch.Tensor:
    """L = (1/N) sum_j ||g(K_j) - V_j||^2 per batch element and head.  K, V: (B, H, N, d)"""
    return (inner_forward(K, W1, W2) - V).pow(2).sum(-1).mean(-1)


def gradient_sums(
    K: torch.Tensor, V: torch.Tensor, W1: torch.Tensor, W2: torch.Tensor, mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Unscaled gradient sums over the memory tokens, at the slow weights.

    K, V: (B, H, N, d)   W1, W2: (H, d, d)   mask: (B, N), 1 for real tokens, 0 for padding
    -> S1, S2: (B, H, d, d) with grad_Wi = (2 / N) * Si
    """
    A = K @ W1  # (B, H, N, d)
    B = K @ W2
    s = torch.sigmoid(B)
    G = B * s  # SiLU(B)
    E = (A * G - V) * mask[:, None, :, None].to(K.dtype)  # padding contributes nothing
    Kt = K.transpose(-1, -2)  # (B, H, d, N)
    S1 = Kt @ (E * G)
    S2 = Kt @ (E * A * s * (1 + B * (1 - s)))
    return S1, S2


def fast_weights(
    W: torch.Tensor, S: torch.Tensor, count: torch.Tensor, eta: torch.Tensor
) -> torch.Tensor:
    """One normalized step from the slow init: W^ = W - eta * grad / (||grad||_F + 1).

    W: (H, d, d) slow weights   S: (B, H, d, d) gradient sums   count: (B,) memory tokens N
    -> (B, H, d, d). With N = 0 (empty memory) the gradient is zero and W^ = W exactly.
    """
    scale = torch.where(
        count > 0, 2.0 / count.clamp(min=1).to(S.dtype), torch.zeros_like(S[:, 0, 0, 0])
    )
    grad = S * scale[:, None, None, None]
    norm = torch.linalg.matrix_norm(grad, ord="fro")[..., None, None]  # (B, H, 1, 1)
    return W - eta * grad / (norm + 1.0)
