"""Coarse match determination (paper Sec. 3.4): correlation, dual softmax, mutual nearest neighbour."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..geometry import no_autocast


def similarity_matrix(
    feat0: torch.Tensor,
    feat1: torch.Tensor,
    temperature: float,
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
) -> torch.Tensor:
    """``C = tau F_A F_B^T`` on features scaled by ``1/sqrt(C)`` (decision, note 9: LoFTR's scaling).

    Args: ``feat0`` (B, N, C), ``feat1`` (B, M, C); masks (B, N) / (B, M) bool.
    Returns: ``(B, N, M)`` fp32 logits; pairs involving a masked cell are set to the fp32 minimum
    (finite, so rows that are entirely masked give a uniform softmax rather than NaN).
    """
    c = feat0.shape[-1]
    with no_autocast(feat0.device):  # fp32 logits under autocast too: they decide the matches
        sim = torch.einsum("bnc,bmc->bnm", feat0.float(), feat1.float() * (temperature / c))
    if mask0 is not None and mask1 is not None and not (mask0.all() and mask1.all()):
        # in place, rows then columns: no second N x M buffer and no N x M bool mask (einsum's backward
        # needs its inputs only, so this is safe under autograd)
        low = torch.finfo(sim.dtype).min
        sim.masked_fill_(~mask0[:, :, None], low).masked_fill_(~mask1[:, None, :], low)
    return sim


def _logsumexp_lean(x: torch.Tensor, dim: int, chunk: int = 2048) -> torch.Tensor:
    """``logsumexp`` over ``dim`` of a ``(B, N, M)`` tensor, computed over slices along the other
    axis so that the exp temporary is ``chunk`` rows/columns wide instead of N x M (inference)."""
    other = 2 if dim == 1 else 1
    parts = [
        torch.logsumexp(x.narrow(other, k, min(chunk, x.shape[other] - k)), dim=dim, keepdim=True)
        for k in range(0, x.shape[other], chunk)
    ]
    return torch.cat(parts, dim=other)


def dual_softmax(
    sim: torch.Tensor,
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
    inplace: bool = False,
) -> torch.Tensor:
    """Assignment ``S = softmax_rows(C) * softmax_cols(C)`` ``(B, N, M)``; zero on masked pairs.

    Computed as ``exp(2 C - lse_rows - lse_cols)``. With ``inplace`` (inference, no autograd) ``sim`` is
    overwritten by the result and the log-sum-exps run on slices: one N x M buffer in all instead of
    four (1.7 GB each in fp32 at 1152x1152).
    """
    if inplace:
        lse_r, lse_c = _logsumexp_lean(sim, 2), _logsumexp_lean(sim, 1)
        conf = sim.mul_(2.0).sub_(lse_r).sub_(lse_c).exp_()
    else:
        lse_r = torch.logsumexp(sim, dim=2, keepdim=True)
        lse_c = torch.logsumexp(sim, dim=1, keepdim=True)
        conf = torch.exp(2.0 * sim - lse_r - lse_c)
    if mask0 is not None and mask1 is not None and not (mask0.all() and mask1.all()):
        if inplace:
            conf.masked_fill_(~mask0[:, :, None], 0.0).masked_fill_(~mask1[:, None, :], 0.0)
        else:
            conf = conf * mask0[:, :, None] * mask1[:, None, :]
    return conf


def erode_mask(mask: torch.Tensor, r: int) -> torch.Tensor:
    """Remove ``r`` cells next to the border of the valid region (and the map edge): ``(B, H, W)`` bool."""
    if r <= 0:
        return mask
    inv = F.pad((~mask).float()[:, None], (r, r, r, r), value=1.0)
    return F.max_pool2d(inv, 2 * r + 1, stride=1)[:, 0] < 0.5


def mutual_nearest_matches(
    conf: torch.Tensor,
    threshold: float,
    hw0: tuple[int, int],
    hw1: tuple[int, int],
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
    border_rm: int = 0,
    max_matches: int | None = None,
) -> dict:
    """Matches ``(b, i, j)`` where ``S(i, j)`` is the maximum of its row and column and above ``threshold``.

    Args:
        conf: ``(B, N, M)`` assignment; ``hw0``/``hw1``: coarse grid sizes; masks ``(B, N)``/``(B, M)``.
        border_rm: cells removed next to the border of each image's valid region (padding aware).
        max_matches: keep at most this many per batch element (highest score), or all.
    Returns: dict with ``b_ids``, ``i_ids``, ``j_ids`` (K,) long and ``scores`` (K,).
    """
    b, n, m = conf.shape
    # O(N + M) mutual check on the two argmax vectors instead of N x M comparisons
    row_val, row_arg = conf.max(dim=2)  # (B, N): best j for each i
    col_arg = conf.argmax(dim=1)  # (B, M): best i for each j
    i_all = torch.arange(n, device=conf.device).expand(b, n)
    keep = (torch.gather(col_arg, 1, row_arg) == i_all) & (row_val > threshold)
    if border_rm > 0:
        m0 = (
            torch.ones(b, *hw0, dtype=torch.bool, device=conf.device)
            if mask0 is None
            else mask0.view(b, *hw0)
        )
        m1 = (
            torch.ones(b, *hw1, dtype=torch.bool, device=conf.device)
            if mask1 is None
            else mask1.view(b, *hw1)
        )
        keep = (
            keep
            & erode_mask(m0, border_rm).view(b, n)
            & torch.gather(erode_mask(m1, border_rm).view(b, m), 1, row_arg)
        )
    b_ids, i_ids = keep.nonzero(as_tuple=True)
    j_ids = row_arg[b_ids, i_ids]
    scores = row_val[b_ids, i_ids]
    if max_matches is not None and scores.numel() > 0:
        keep_idx = []
        for bi in range(b):  # loop over the batch only
            idx = (b_ids == bi).nonzero(as_tuple=True)[0]
            if idx.numel() > max_matches:
                idx = idx[scores[idx].topk(max_matches).indices.sort().values]
            keep_idx.append(idx)
        idx = torch.cat(keep_idx)
        b_ids, i_ids, j_ids, scores = b_ids[idx], i_ids[idx], j_ids[idx], scores[idx]
    return {"b_ids": b_ids, "i_ids": i_ids, "j_ids": j_ids, "scores": scores}
