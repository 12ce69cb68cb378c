"""The transformer layers' attention under bfloat16 autocast: float32 where it trains, bfloat16
where it serves."""

import torch
import torch.nn.functional as F

from taskanchor.backbone.transformer import attention


def _qkv(seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(2, 4, 6, 8, generator=g).to(torch.bfloat16) for _ in range(3)]


def test_training_under_autocast_attends_in_float32_with_float32_gradients():
    q, k, v = (x.requires_grad_() for x in _qkv())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = attention(q, k, v, None)
    assert y.dtype == torch.float32
    reference = F.scaled_dot_product_attention(q.float(), k.float(), v.float())
    torch.testing.assert_close(y, reference)
    y.sum().backward()
    assert q.grad is not None and q.grad.dtype == torch.bfloat16  # back to its input's dtype


def test_inference_under_autocast_stays_in_bfloat16():
    q, k, v = _qkv()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        y = attention(q, k, v, None)
    assert y.dtype == torch.bfloat16


def test_a_key_mask_is_kept_in_either_precision():
    q, k, v = _qkv(1)
    mask = torch.tensor([True] * 5 + [False])[None, None, None, :].expand(2, 1, 1, 6)
    changed = v.clone()
    changed[..., 5, :] += 100  # a masked key's value must not reach the output
    for grad in (True, False):
        with torch.set_grad_enabled(grad), torch.autocast("cpu", dtype=torch.bfloat16):
            torch.testing.assert_close(attention(q, k, v, mask), attention(q, k, changed, mask))
