"""Training losses of Sec. 3.5 and the supplement: ``L = L_ce + L_f + lambda1 L_cs + lambda2 L_flow``,
plus the project's ``L_epi`` for real footage without depth (off unless ``lambda_epi > 0``).

Every loss casts its inputs to fp32 first and uses no large sentinel constants, so it stays finite
when the network runs in fp16 / bf16. Units: coarse positions and flows are in 1/8-grid cells (the
unit of the model's flow output, docs/conventions.md), fine offsets in units of the refinement
radius ``R``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from ..errors import UserError
from ..geometry import grid_coordinates, no_autocast


@dataclass(frozen=True)
class LossConfig:
    """Switches and weights of the loss terms, and how fine supervision picks its coarse matches.

    ``lambda_cs`` is the paper's lambda1 (1 outdoor, 5 indoor), ``lambda_flow`` its lambda2 (0.1).
    The fine loss is computed on at most ``fine_max_matches`` coarse matches per batch: predicted
    matches first, then ground-truth matches padded in so that at least ``fine_min_gt`` of them
    (when the batch has that many) are used (LoFTR's training recipe).
    """

    coarse: bool = True  # L_ce, focal loss on the assignment matrix
    fine: bool = True  # L_f
    spatial_softmax: bool = True  # L_cs
    flow: bool = True  # L_flow
    lambda_cs: float = 1.0
    lambda_flow: float = 0.1
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    pos_weight: float = 1.0
    neg_weight: float = 1.0
    cs_units: str = "cells"  # L_cs positions: "cells" of the 1/8 grid or "normalized" (/ max(H8, W8))
    fine_max_matches: int = 1024
    fine_min_gt: int = 200
    fine_pred_threshold: float = 0.2
    # L_epi (not in the paper): batches with sparse tracks only (real footage without depth); the
    # refined predicted matches' distance to their epipolar line, in units of R. 0 switches it off.
    lambda_epi: float = 0.0

    def __post_init__(self) -> None:
        if self.cs_units not in ("cells", "normalized"):
            raise UserError(f"loss.cs_units must be 'cells' or 'normalized', got {self.cs_units!r}")

    @classmethod
    def from_dict(cls, values: dict | None) -> LossConfig:
        """Build from a YAML mapping; unknown keys raise :class:`UserError`."""
        values = dict(values or {})
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise UserError(f"unknown loss option(s): {', '.join(unknown)}")
        return cls(**values)


def _zero_like_graph(t: torch.Tensor) -> torch.Tensor:
    """A scalar 0 that stays connected to ``t``'s graph (keeps every parameter in DDP's reduction)."""
    return t.float().sum() * 0.0


def focal_loss(
    conf_matrix: torch.Tensor,
    conf_gt: torch.Tensor,
    weight: torch.Tensor | None = None,
    alpha: float = 0.25,
    gamma: float = 2.0,
    pos_weight: float = 1.0,
    neg_weight: float = 1.0,
    eps: float = 1e-6,
) -> torch.Tensor:
    """Coarse classification loss ``L_ce`` (eq. 14) as a focal loss on the assignment matrix ``S``.

    ``-alpha (1 - S)^gamma log S`` averaged over ground-truth matches plus
    ``-alpha S^gamma log(1 - S)`` averaged over the other entries; the two averages are taken
    separately (positives are ~1/N of the entries) and ``S`` is clamped to ``[eps, 1 - eps]``. Eq. 14
    weights both sums equally, so ``alpha`` scales both (LoFTR's recipe), not ``1 - alpha`` the
    negatives.

    Args:
        conf_matrix: ``(B, N, M)`` dual-softmax assignment ``S``. conf_gt: ``(B, N, M)`` bool.
        weight: ``(B, N, M)`` entry weights, e.g. ``mask0_c[..., None] & mask1_c[:, None]``
            (padding entries get 0), or None.
    """
    conf = conf_matrix.float().clamp(eps, 1.0 - eps)
    gt = conf_gt.bool()
    # Positives are sparse: gather them. Negatives: one dense term, masked (no dense weight copies).
    b, i, j = gt.nonzero(as_tuple=True)
    p = conf[b, i, j]
    w_pos = torch.ones_like(p) if weight is None else weight[b, i, j].float()
    loss_pos = (-alpha * (1.0 - p).pow(gamma) * p.log() * w_pos).sum() / w_pos.sum().clamp(min=1.0)
    neg = -alpha * conf.pow(gamma) * torch.log1p(-conf)
    if weight is None:
        loss_neg = neg.masked_fill(gt, 0.0).sum() / (~gt).sum().clamp(min=1)
    elif weight.dtype == torch.bool:
        neg_mask = weight & ~gt
        loss_neg = neg.masked_fill(~neg_mask, 0.0).sum() / neg_mask.sum().clamp(min=1)
    else:
        w_neg = weight.float().masked_fill(gt, 0.0)
        loss_neg = (neg * w_neg).sum() / w_neg.sum().clamp(min=1.0)
    if p.numel() == 0:
        loss_pos = _zero_like_graph(conf_matrix)
    return pos_weight * loss_pos + neg_weight * loss_neg


def spatial_softmax_loss(
    sim_matrix: torch.Tensor,
    b_ids: torch.Tensor,
    i_ids: torch.Tensor,
    j_ids: torch.Tensor,
    hw1_c: tuple[int, int],
    mask1_c: torch.Tensor | None = None,
    normalized: bool = False,
) -> torch.Tensor:
    """Spatial-softmax loss ``L_cs`` (eq. 15): squared distance between the expected position
    ``sum_j p(j | i) P_j`` and the ground-truth position, averaged over ground-truth matches.

    ``p(j | i)`` is a softmax over row ``i`` of the logits ``sim_matrix`` (not the dual-softmax ``S``):
    the rows of ``S`` do not sum to one (``S`` is the product of a row and a column softmax), so
    ``sum_j S(i, j) P_j`` would be pulled towards the grid origin whenever the row is not confident,
    and its gradient vanishes where ``S`` is small. The row softmax is the proper distribution over
    target cells (as in CAPS, which the paper cites) and is one factor of ``S``, so both losses push
    the same logits. Positions ``P_j`` and the target (the ground-truth cell ``j``) are in 1/8-grid
    cells of image 1 (the paper's "coordinates of each entry of the assignment matrix"; the unit of
    the flow loss too), or with ``normalized`` divided by ``max(H8, W8)``. The paper does not say
    which; in cells the term starts large (tens) and dominates ``L_ce`` early in training.

    Args:
        sim_matrix: ``(B, N, M)`` logits. b_ids, i_ids, j_ids: ``(K,)`` ground-truth matches.
        hw1_c: ``(H8, W8)`` of image 1. mask1_c: ``(B, M)`` bool valid cells (padding excluded).
    """
    if b_ids.numel() == 0:
        return _zero_like_graph(sim_matrix)
    rows = sim_matrix[b_ids, i_ids].float()  # (K, M)
    if mask1_c is not None:
        rows = rows.masked_fill(~mask1_c[b_ids].bool(), float("-inf"))
    prob = torch.softmax(rows, dim=-1)
    cells = grid_coordinates(*hw1_c, device=rows.device).reshape(-1, 2)  # (M, 2) (x, y)
    if normalized:
        cells = cells / max(hw1_c)
    expected = prob @ cells
    return (expected - cells[j_ids]).pow(2).sum(-1).mean()


def flow_nll(
    flow: torch.Tensor,
    log_sigma: torch.Tensor,
    flow_gt: torch.Tensor,
    valid: torch.Tensor,
    log_sigma_range: tuple[float, float] = (-10.0, 10.0),
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sum over valid cells of the Gaussian negative log-likelihood of the supplement's flow loss:
    ``w_x + w_y + 0.5 e^{-2 w_x} dx^2 + 0.5 e^{-2 w_y} dy^2`` with ``w = log sigma``, ``d = u_gt - u``
    (``log 2 pi`` dropped). ``w`` is clamped to ``log_sigma_range`` so ``e^{-2w}`` stays finite in fp32.

    Args: flow, log_sigma, flow_gt: ``(B, h, w, 2)``; valid: ``(B, h, w)`` bool.
    Returns: (sum of the per-cell losses, number of valid cells), both scalars.
    """
    w = log_sigma.float().clamp(*log_sigma_range)
    d2 = (flow_gt.float() - flow.float()).pow(2)
    per_cell = (w + 0.5 * torch.exp(-2.0 * w) * d2).sum(-1)
    mask = valid.bool()
    return (per_cell * mask).sum(), mask.sum()


def flow_loss(flows: list[dict], flow_gt: dict) -> torch.Tensor:
    """``L_flow`` (eq. 16 with the supplement's form): the flow NLL averaged over every valid 1/32
    cell of both directions and of every cross block's prediction (``flows`` as in
    docs/conventions.md; ``flow_gt`` from :func:`affineformer.training.supervision.flow_ground_truth`)."""
    if not flows:
        raise ValueError("flow loss needs at least one flow prediction")
    total, count = None, None
    for pred in flows:
        for k in (0, 1):
            s, n = flow_nll(
                pred[f"flow{k}"], pred[f"log_sigma{k}"], flow_gt[f"flow{k}"], flow_gt[f"valid{k}"]
            )
            total = s if total is None else total + s
            count = n if count is None else count + n
    return total / count.clamp(min=1)


def fine_loss(offset: torch.Tensor, offset_gt: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``L_f``: mean over supervised matches of ``||offset - offset_gt||^2`` (offsets in units of
    ``R``; ``(K, 2)``, ``valid`` ``(K,)`` bool)."""
    mask = valid.bool()
    if not mask.any():
        return _zero_like_graph(offset)
    return (offset.float()[mask] - offset_gt.float()[mask]).pow(2).sum(-1).mean()


def epipolar_loss(distance: torch.Tensor, valid: torch.Tensor, radius: float) -> torch.Tensor:
    """``L_epi`` (the project's addition for real footage without depth, not a paper equation): mean
    over ``valid`` matches of ``(d / R)^2``, ``d`` ``(K,)`` the pixel distance of the refined point from
    the epipolar line of its source point (:func:`~affineformer.training.supervision.epipolar_line_distance`).
    It constrains the fine stage on matches that no track supervises, in the one direction the pose
    fixes; ~0 when every refined point lies on its line."""
    mask = valid.bool()
    if not mask.any():
        return _zero_like_graph(distance)
    return (distance.float()[mask] / radius).pow(2).mean()


def padding_weight(mask0_c: torch.Tensor | None, mask1_c: torch.Tensor | None) -> torch.Tensor | None:
    """``(B, N, M)`` bool outer product of the valid-cell masks (None when no mask is given)."""
    if mask0_c is None or mask1_c is None:
        return None
    return mask0_c.bool()[:, :, None] & mask1_c.bool()[:, None, :]


def total_loss(
    cfg: LossConfig,
    feats: dict,
    coarse_gt: dict,
    flow_gt: dict | None = None,
    fine: dict | None = None,
) -> dict[str, torch.Tensor]:
    """``L = L_ce + L_f + lambda1 L_cs + lambda2 L_flow`` (eq. 17), each term switchable in ``cfg``.

    Args:
        feats: ``model.extract`` output (``conf_matrix``, ``sim_matrix``, ``flows``, ``hw1_c``, masks).
        coarse_gt: :func:`~affineformer.training.supervision.coarse_ground_truth` (with ``conf_matrix_gt``).
        flow_gt: :func:`~affineformer.training.supervision.flow_ground_truth` (needed when ``cfg.flow``).
        fine: dict with ``offset``, ``offset_gt`` ``(K, 2)`` and ``valid`` ``(K,)`` (when ``cfg.fine``);
            with sparse tracks also ``epi_distance``, ``epi_valid`` ``(K',)`` and ``radius`` (``L_epi``,
            when ``cfg.lambda_epi > 0``). A ``conf_weight`` in ``coarse_gt`` (sparse tracks: the known
            entries) restricts ``L_ce``'s negatives.

    Returns:
        dict with ``loss`` and the unweighted terms ``loss_ce``, ``loss_f``, ``loss_cs``, ``loss_flow``
        (only those switched on). Computed in fp32 also under autocast (the network's geometry outputs
        are fp32 already, see :func:`affineformer.geometry.no_autocast`).
    """
    with no_autocast(feats["conf_matrix"].device):
        return _total_loss(cfg, feats, coarse_gt, flow_gt, fine)


def _total_loss(cfg, feats, coarse_gt, flow_gt, fine) -> dict[str, torch.Tensor]:
    mask0_c, mask1_c = feats.get("mask0_c"), feats.get("mask1_c")
    terms: dict[str, torch.Tensor] = {}
    loss = None

    def add(name: str, value: torch.Tensor, weight: float) -> None:
        nonlocal loss
        terms[name] = value
        loss = value * weight if loss is None else loss + value * weight

    if cfg.coarse:
        weight = padding_weight(mask0_c, mask1_c)
        if "conf_weight" in coarse_gt:
            weight = coarse_gt["conf_weight"] if weight is None else weight & coarse_gt["conf_weight"]
        add("loss_ce", focal_loss(
            feats["conf_matrix"], coarse_gt["conf_matrix_gt"], weight,
            cfg.focal_alpha, cfg.focal_gamma, cfg.pos_weight, cfg.neg_weight,
        ), 1.0)
    if cfg.fine:
        if fine is None:
            raise ValueError("the fine loss is on but no fine predictions were given")
        add("loss_f", fine_loss(fine["offset"], fine["offset_gt"], fine["valid"]), 1.0)
        if cfg.lambda_epi > 0 and "epi_distance" in fine:
            epi = epipolar_loss(fine["epi_distance"], fine["epi_valid"], fine["radius"])
            add("loss_epi", epi, cfg.lambda_epi)
    if cfg.spatial_softmax:
        add("loss_cs", spatial_softmax_loss(
            feats["sim_matrix"], coarse_gt["b_ids"], coarse_gt["i_ids"], coarse_gt["j_ids"],
            tuple(feats["hw1_c"]), mask1_c, normalized=cfg.cs_units == "normalized",
        ), cfg.lambda_cs)
    if cfg.flow:
        if flow_gt is None:
            raise ValueError("the flow loss is on but no flow ground truth was given")
        add("loss_flow", flow_loss(feats["flows"], flow_gt), cfg.lambda_flow)
    if loss is None:
        raise UserError("every loss term is switched off; enable at least one in the `loss` section")
    return {"loss": loss, **terms}
