"""Coarse match determination (paper Sec. 3.4): correlation, dual softmax, mutual nearest neighbour."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..geometry import no_autocast
from .tracing import exporting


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
    if mask0 is not None and mask1 is not None and (exporting() or not (mask0.all() and mask1.all())):
        # in place, rows then columns: no second N x M buffer and no N x M bool mask (einsum's backward
        # needs its inputs only, so this is safe under autograd)
        low = torch.finfo(sim.dtype).min
        sim.masked_fill_(~mask0[:, :, None], low).masked_fill_(~mask1[:, None, :], low)
    return sim


def dual_logsumexp(sim: torch.Tensor, chunk: int = 64) -> tuple[torch.Tensor, torch.Tensor]:
    """Row and column ``logsumexp`` ``(B, N, 1)``, ``(B, 1, M)`` of ``sim`` ``(B, N, M)`` in one sweep
    over blocks of ``chunk`` rows (inference, no autograd).

    Each block is read once while it sits in cache and exponentiated twice in one reused buffer: with
    its rows' maxima for the row sums, with the column maxima (one vectorised pass first) for the column
    sums accumulated over blocks. Exact (each exponent is <= 0); about 2.7x faster on CPU than two
    ``torch.logsumexp`` calls, whose N x M temporaries cost more than the arithmetic.
    """
    b, n, m = sim.shape
    max_c = sim.amax(dim=1, keepdim=True)  # (B, 1, M)
    sum_c = torch.zeros_like(max_c)
    lse_r = sim.new_empty(b, n, 1)
    buf = sim.new_empty(b, min(chunk, n), m)
    for k in range(0, n, chunk):
        block = sim[:, k : k + chunk]
        tmp = buf[:, : block.shape[1]]
        max_r = block.amax(dim=2, keepdim=True)
        lse_r[:, k : k + chunk] = torch.sub(block, max_r, out=tmp).exp_().sum(2, keepdim=True).log_() + max_r
        sum_c += torch.sub(block, max_c, out=tmp).exp_().sum(1, keepdim=True)
    return lse_r, sum_c.log_().add_(max_c)


def dual_softmax(
    sim: torch.Tensor,
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
    inplace: bool = False,
) -> torch.Tensor:
    """Assignment ``S = softmax_rows(C) * softmax_cols(C)`` ``(B, N, M)``; zero on masked pairs.

    Computed as ``exp(2 C - lse_rows - lse_cols)``. With ``inplace`` (inference, no autograd) ``sim`` is
    overwritten by the result and the log-sum-exps come from :func:`dual_logsumexp`: one N x M buffer in
    all instead of four (1.7 GB each in fp32 at 1152x1152).
    """
    if inplace:
        lse_r, lse_c = dual_logsumexp(sim)
        conf = sim.mul_(2.0).sub_(lse_r).sub_(lse_c).exp_()
    else:
        lse_r = torch.logsumexp(sim, dim=2, keepdim=True)
        lse_c = torch.logsumexp(sim, dim=1, keepdim=True)
        conf = torch.exp(2.0 * sim - lse_r - lse_c)
    if mask0 is not None and mask1 is not None and (exporting() or not (mask0.all() and mask1.all())):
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


def assignment_maxima(conf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Row maxima ``(B, N)``, their columns ``(B, N)`` long and column maxima ``(B, M)`` of an assignment
    ``(B, N, M)`` (column maxima by ``amax``, a vectorised reduction over rows; an argmax over dim 1
    is strided and 5-8x slower on CPU)."""
    row_val, row_arg = conf.max(dim=2)
    return row_val, row_arg, conf.amax(dim=1)


def dual_softmax_maxima(
    sim: torch.Tensor, chunk: int = 64
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`assignment_maxima` of :func:`dual_softmax` ``(sim)`` without materialising the assignment
    (inference, no autograd).

    After :func:`dual_logsumexp`, one more sweep over blocks of ``chunk`` rows computes ``log S = 2 C -
    lse_rows - lse_cols`` in a reused buffer and takes its row and column maxima while the block is in
    cache: three N x M passes instead of the seven of the dense assignment and its maxima. Masked
    pairs (logits at the fp32 minimum, see :func:`similarity_matrix`) get ``S = 0``, as in
    :func:`dual_softmax`.
    """
    lse_r, lse_c = dual_logsumexp(sim, chunk)
    b, n, m = sim.shape
    row_val = sim.new_empty(b, n)
    row_arg = torch.empty(b, n, dtype=torch.long, device=sim.device)
    col_max = sim.new_full((b, 1, m), float("-inf"))
    buf = sim.new_empty(b, min(chunk, n), m)
    for k in range(0, n, chunk):
        block = sim[:, k : k + chunk]
        log_s = torch.mul(block, 2.0, out=buf[:, : block.shape[1]]).sub_(lse_c).sub_(lse_r[:, k : k + chunk])
        torch.max(log_s, dim=2, out=(row_val[:, k : k + chunk], row_arg[:, k : k + chunk]))
        torch.maximum(col_max, log_s.amax(dim=1, keepdim=True), out=col_max)
    return row_val.exp_(), row_arg, col_max[:, 0].exp_()


def mutual_nearest_matches(
    conf: torch.Tensor | tuple[torch.Tensor, torch.Tensor, torch.Tensor],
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
        conf: ``(B, N, M)`` assignment, or its :func:`assignment_maxima` (e.g. from
            :func:`dual_softmax_maxima`); ``hw0``/``hw1``: coarse grid sizes; masks ``(B, N)``/``(B, M)``.
        border_rm: cells removed next to the border of each image's valid region (padding aware).
        max_matches: keep at most this many per batch element (highest score), or all.
    Returns: dict with ``b_ids``, ``i_ids``, ``j_ids`` (K,) long and ``scores`` (K,).
    """
    # O(N + M) mutual check: (i, j) with j the best of row i is mutual when S(i, j) is also the maximum
    # of column j; an exact tie within a column (measure zero for real scores) would keep both rows.
    row_val, row_arg, col_max = assignment_maxima(conf) if isinstance(conf, torch.Tensor) else conf
    (b, n), m = row_val.shape, col_max.shape[1]
    device = row_val.device
    keep = (row_val >= torch.gather(col_max, 1, row_arg)) & (row_val > threshold)
    if border_rm > 0:
        m0 = (
            torch.ones(b, *hw0, dtype=torch.bool, device=device)
            if mask0 is None
            else mask0.view(b, *hw0)
        )
        m1 = (
            torch.ones(b, *hw1, dtype=torch.bool, device=device)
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
