"""One pre-norm CA-TTT block (docs/method.md section 2; the paper's appendix "CA-TTT Computation
Details").

    Q = LN_z(Z) W_Q        K = RoPE(LN_m(M) W_K)        V = LN_m(M) W_V       (8 heads x 64)
    W^_i = W_i - eta * grad_i / (||grad_i|| + 1)          one step on L = (1/N) sum ||g(K) - V||^2
    R = (Q W^_1) * SiLU(Q W^_2) -> per-head LN -> merge heads -> W_O      Z <- Z + R
    Z <- Z + MLP(LN(Z))

The memory enters only through the gradient sums (S1, S2, N); `memory_sums` computes them from
memory tokens and `forward` reads them out, so the reference path (recompute the sums from the
whole bank) and the serving path (keep them running) share every other line.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from taskanchor.adapter.config import AdapterConfig
from taskanchor.adapter.inner_model import fast_weights, gradient_sums
from taskanchor.adapter.rope import apply_rope


class CATTTBlock(nn.Module):
    def __init__(self, config: AdapterConfig) -> None:
        super().__init__()
        w, h, d = config.width, config.heads, config.head_dim
        self.heads, self.head_dim = h, d
        self.rope_base = config.rope_base
        self.norm_z = nn.LayerNorm(w, eps=config.ln_eps)
        self.norm_m = nn.LayerNorm(w, eps=config.ln_eps)
        self.W_Q = nn.Linear(w, w, bias=False)
        self.W_K = nn.Linear(w, w, bias=False)
        self.W_V = nn.Linear(w, w, bias=False)
        self.W_O = nn.Linear(w, w, bias=False)
        self.W1 = nn.Parameter(torch.randn(h, d, d) / d**0.5)  # slow weights of g, per head
        self.W2 = nn.Parameter(torch.randn(h, d, d) / d**0.5)
        self.norm_r_weight = nn.Parameter(torch.ones(h, d))  # per-head readout LayerNorm
        self.norm_r_bias = nn.Parameter(torch.zeros(h, d))
        self.ln_eps = config.ln_eps
        self.norm_mlp = nn.LayerNorm(w, eps=config.ln_eps)
        self.mlp = nn.Sequential(
            nn.Linear(w, config.mlp_ratio * w),
            nn.GELU(),
            nn.Dropout(config.dropout),
            nn.Linear(config.mlp_ratio * w, w),
        )
        self.dropout = nn.Dropout(config.dropout)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        """(B, n, H*d) -> (B, H, n, d)"""
        b, n, _ = x.shape
        return x.view(b, n, self.heads, self.head_dim).transpose(1, 2)

    def memory_kv(
        self, M: torch.Tensor, position: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """K, V of memory tokens.   M: (B, N, w)   position: (B, N) frame index -> (B, H, N, d)"""
        m = self.norm_m(M)
        K = apply_rope(self._split(self.W_K(m)), position, self.rope_base)
        V = self._split(self.W_V(m))
        return K, V

    def memory_sums(
        self, M: torch.Tensor, position: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Gradient sums S1, S2 (B, H, d, d) of the memory tokens M (B, N, w); mask (B, N)."""
        K, V = self.memory_kv(M, position)
        return gradient_sums(K, V, self.W1, self.W2, mask)

    def memory_frame_sums(
        self, M: torch.Tensor, position: torch.Tensor, mask: torch.Tensor, tokens_per_frame: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Gradient sums of each memory frame on its own.

        M: (B, F * S, w) frames of S tokens   position, mask: (B, F * S)  ->  (B, F, H, d, d) x 2
        """
        K, V = self.memory_kv(M, position)  # (B, H, F * S, d)
        b, h, n, d = K.shape
        f = n // tokens_per_frame

        def per_frame(x: torch.Tensor) -> torch.Tensor:  # (B, H, F*S, d) -> (B*F, H, S, d)
            return x.view(b, h, f, tokens_per_frame, d).transpose(1, 2).reshape(b * f, h, -1, d)

        frame_mask = mask.reshape(b * f, tokens_per_frame)
        S1, S2 = gradient_sums(per_frame(K), per_frame(V), self.W1, self.W2, frame_mask)
        return S1.view(b, f, h, d, d), S2.view(b, f, h, d, d)

    def forward(
        self,
        Z: torch.Tensor,
        S1: torch.Tensor,
        S2: torch.Tensor,
        count: torch.Tensor,
        eta: torch.Tensor,
    ) -> torch.Tensor:
        """Z: (B, T, w) queries   S1, S2: (B, H, d, d)   count: (B,) memory tokens  ->  (B, T, w)"""
        W1_hat = fast_weights(self.W1, S1, count, eta)  # (B, H, d, d), discarded after this call
        W2_hat = fast_weights(self.W2, S2, count, eta)
        Q = self._split(self.W_Q(self.norm_z(Z)))  # (B, H, T, d)
        R = (Q @ W1_hat) * F.silu(Q @ W2_hat)  # (B, H, T, d)
        R = F.layer_norm(R, (self.head_dim,), eps=self.ln_eps)
        R = R * self.norm_r_weight[:, None, :] + self.norm_r_bias[:, None, :]
        b, _, t, _ = R.shape
        R = R.transpose(1, 2).reshape(b, t, self.heads * self.head_dim)  # merge heads
        Z = Z + self.dropout(self.W_O(R))
        return Z + self.dropout(self.mlp(self.norm_mlp(Z)))
