"""Deformable local attention (Sec. 3.2.3), selective fusion (eq. 13) and the border rule."""

import math

import torch
import torch.nn.functional as F

from affineformer.geometry import grid_coordinates
from affineformer.model.fusion import SelectiveFusion, fusion_weights
from affineformer.model.local_attention import (
    DeformableLocalAttention,
    border_windows,
    sample_target_patches,
    target_patch_positions,
)


def identity_field(b, hw, ww):
    aff = torch.zeros(b, hw, ww, 2, 3)
    aff[..., 0, 0] = 1
    aff[..., 1, 1] = 1
    return aff


def reference_window_attention(mod, f_s, f_t, l, pad):
    """Plain (rectangular) window attention written with unfold: each l x l source window attends
    to the (l + 2 pad)^2 target cells centred on the same window; out-of-map keys are masked."""
    b, c, h, w = f_s.shape
    heads, d = mod.n_heads, c // mod.n_heads
    q = mod.q(f_s)
    k, v = mod.kv(f_t).chunk(2, dim=1)
    n = l + 2 * pad
    ones = torch.ones(b, 1, h, w)

    def windows(x, size, stride, p):
        u = F.unfold(x, size, padding=p, stride=stride)  # (B, C*size*size, nW)
        return u.reshape(b, x.shape[1], size * size, -1).permute(0, 3, 2, 1)  # (B, nW, size^2, C)

    qw = windows(q, l, l, 0)
    kw, vw, mw = windows(k, n, l, pad), windows(v, n, l, pad), windows(ones, n, l, pad)[..., 0] > 0.5
    out = torch.zeros_like(qw)
    for hd in range(heads):
        sl = slice(hd * d, (hd + 1) * d)
        logits = qw[..., sl] @ kw[..., sl].transpose(-1, -2) / math.sqrt(d)
        logits = logits.masked_fill(~mw[:, :, None, :], float("-inf"))
        out[..., sl] = logits.softmax(-1) @ vw[..., sl]
    hw, ww = h // l, w // l
    out = out.reshape(b, hw, ww, l, l, c).permute(0, 5, 1, 3, 2, 4).reshape(b, c, h, w)
    return mod.merge(out)


def test_identity_affine_equals_plain_window_attention_alpha1():
    torch.manual_seed(0)
    mod = DeformableLocalAttention(16, 2, window=4, alpha=1)
    f_s, f_t = torch.randn(2, 16, 8, 12), torch.randn(2, 16, 8, 12)
    out, empty = mod(f_s, f_t, identity_field(2, 2, 3))
    ref = reference_window_attention(mod, f_s, f_t, 4, 0)
    assert not empty.any()
    assert torch.allclose(out, ref, atol=1e-5)


def test_identity_affine_equals_plain_window_attention_alpha2():
    # alpha = 2: an 8x8 target patch centred on the 4x4 window, i.e. 2 extra cells on each side
    torch.manual_seed(1)
    mod = DeformableLocalAttention(16, 4, window=4, alpha=2)
    f_s, f_t = torch.randn(1, 16, 12, 8), torch.randn(1, 16, 12, 8)
    out, _ = mod(f_s, f_t, identity_field(1, 3, 2))
    ref = reference_window_attention(mod, f_s, f_t, 4, 2)
    assert torch.allclose(out, ref, atol=1e-5)


def test_sampled_patch_lands_where_the_affine_puts_it():
    # target "features" are the cell coordinates themselves: bilinear sampling of a linear function is
    # exact, so each sampled token must carry the coordinates A (p) of its sampling point
    h, w = 16, 20
    coords = grid_coordinates(h, w).permute(2, 0, 1)[None]  # (1, 2, H, W): channel 0 = x, 1 = y
    ang = 0.4
    lin = torch.tensor([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]]) * 0.9
    aff = torch.zeros(1, 2, 2, 2, 3)
    aff[..., :2] = lin
    aff[..., 2] = torch.tensor([4.0, 3.0])
    tok, valid = sample_target_patches(coords, aff, 4, 2)
    pos = target_patch_positions(aff, 4, 2)
    # expected positions: A (window centre + offsets); check one window by hand
    centre = torch.tensor([4 * 1 + 1.5, 4 * 0 + 1.5])  # window (row 0, col 1)
    offs = torch.tensor([[-3.5, -3.5], [3.5, 3.5]])  # first and last patch tokens
    expect = (centre + offs) @ lin.T + torch.tensor([4.0, 3.0])
    assert torch.allclose(pos[0, 0, 1, [0, -1]], expect, atol=1e-5)
    inside = (pos[..., 0] > 0) & (pos[..., 0] < w - 1) & (pos[..., 1] > 0) & (pos[..., 1] < h - 1)
    assert inside.sum() > 100
    assert torch.allclose(tok[inside], pos[inside], atol=1e-4)
    assert torch.all(valid[inside])


def test_samples_outside_the_target_are_masked_and_dropped():
    torch.manual_seed(2)
    mod = DeformableLocalAttention(8, 2, window=4, alpha=2)
    aff = identity_field(1, 1, 1)
    aff[..., 2] = torch.tensor([100.0, 0.0])  # far outside the target
    out, empty = mod(torch.randn(1, 8, 4, 4), torch.randn(1, 8, 4, 4), aff)
    assert empty.all() and torch.isfinite(out).all()
    border = border_windows(aff, 4, None, (4, 4))
    assert border.all()
    assert not border_windows(identity_field(1, 1, 1), 4, None, (4, 4)).any()


def test_border_rule_uses_the_target_padding_mask():
    aff = identity_field(1, 1, 2)  # windows at columns 0-3 and 4-7, target 4 x 8 with columns >= 6 padded
    mask = torch.ones(1, 4, 8, dtype=torch.bool)
    mask[..., 6:] = False
    assert border_windows(aff, 4, mask, (4, 8)).tolist() == [[[False, True]]]


def test_fusion_follows_eq13():
    sigma = torch.tensor([[0.1, 0.2], [2.0, 3.0], [10.0, 10.0]])
    a, b, g = torch.tensor(0.3), torch.tensor(1.7), torch.tensor(0.5)
    p = fusion_weights(sigma, a, b, g)
    for k in range(3):
        local = 1.7 / (1 + 0.5 * (sigma[k, 0] + sigma[k, 1]))
        e1, e2 = math.exp(0.3), math.exp(float(local))
        assert abs(float(p[k, 0]) - e1 / (e1 + e2)) < 1e-6
        assert abs(float(p[k, 1]) - e2 / (e1 + e2)) < 1e-6
    assert p[0, 1] > p[1, 1] > p[2, 1]  # larger uncertainty -> lower local weight


def test_selective_fusion_combines_messages_and_zeroes_border():
    fus = SelectiveFusion()
    m_g, m_l = torch.ones(1, 3, 2, 2), 3 * torch.ones(1, 3, 2, 2)
    sigma = torch.full((1, 2, 2, 2), 0.5)
    border = torch.tensor([[[False, True], [False, False]]])
    m, p2 = fus(m_g, m_l, sigma, border)
    p = fusion_weights(sigma, fus.alpha, fus.beta, F.softplus(fus.gamma_raw))
    expect = p[..., 0] * 1 + p[..., 1] * 3
    assert torch.allclose(m[0, 0, 0, 0], expect[0, 0, 0])
    assert float(p2.detach()[0, 0, 1]) == 0.0 and torch.allclose(m[0, :, 0, 1], torch.ones(3))


def test_dot_product_attention_explicit_path_equals_the_fused_kernel():
    """Training in bf16 on a CPU takes the explicit product (fast backward): the same attention as the
    fused kernel, masked keys ignored, gradients flowing."""
    import torch.nn.functional as F

    from affineformer.model.attention import dot_product_attention

    torch.manual_seed(0)
    q, k, v = (torch.randn(6, 2, 5, 8) for _ in range(3))
    mask = torch.rand(6, 1, 1, 5) > 0.3
    mask[..., 0] = True
    ref = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    qb, kb, vb = (t.bfloat16().requires_grad_() for t in (q, k, v))
    out = dot_product_attention(qb, kb, vb, mask)  # grad enabled + bf16 + CPU: the explicit path
    torch.testing.assert_close(out.float(), ref, atol=3e-2, rtol=3e-2)
    out.float().sum().backward()
    assert qb.grad is not None and torch.isfinite(qb.grad.float()).all()
    v2 = vb.detach().clone()
    v2[~mask[:, 0, 0, :].unsqueeze(1).expand(6, 2, 5)] = 1e4  # masked values must not leak
    torch.testing.assert_close(dot_product_attention(qb, kb, v2, mask).float(), out.float())
