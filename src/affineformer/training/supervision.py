"""Ground truth for training: point warps, coarse matches, 1/32 flow and fine offsets.

Everything follows docs/conventions.md: pixel ``(0, 0)`` is centred at ``(0, 0)``, a pixel covers
``[p - 0.5, p + 0.5)``, cell ``c`` of a stride-``s`` grid is centred at ``s * c + (s - 1) / 2`` and pixel
``p`` lies in cell ``floor((p + 0.5) / s)``. Depth maps are sampled at the pixel that contains the
point (nearest neighbour; bilinear depth would invent surfaces across depth edges).

Two geometric paths, picked per batch by :func:`warp_points`: a homography when ``H_0to1`` is in the
batch, otherwise depth + intrinsics + relative pose. The depth warp keeps a point when its depth is
known (> 0), it projects in front of the other camera, inside the other image and on its valid mask,
and the depth read there agrees with the projected depth (relative error below ``depth_tol``); the last
test rejects points hidden behind a closer surface.

A third path serves real footage without depth (:mod:`affineformer.data.real.dataset`): the batch
carries sparse correspondences ``tracks0`` / ``tracks1`` ``(B, P, 2)`` with ``tracks_valid`` ``(B, P)``
(COLMAP tracks seen in both images). Coarse matches are then the cells of the two ends of each track,
and only the rows and columns of those cells are known (``conf_weight``); the flow is read from the
nearest track within ``FLOW_TRACK_RADIUS`` pixels of a 1/32 cell centre; the fine stage is queried at
the tracks themselves (:func:`fine_offsets` of the tracks' other ends), and matches without a track
are held to the epipolar line of the pair's relative pose (:func:`epipolar_line_distance`).

All functions are pure and batched; points of several pairs are passed flat with a batch index
``b_ids`` so that the same code serves dense grids and sparse match lists.
"""

from __future__ import annotations

import torch

from ..geometry import grid_coordinates, grid_to_pixel, no_autocast, pixel_to_grid

COARSE_STRIDE = 8
FLOW_STRIDE = 32
#: Largest distance (pixels) between a 1/32 cell centre and the track that gives its flow. The track's
#: flow is carried over unchanged, so the error grows with the distance times the local change of
#: scale/rotation between the views: 8 px is a quarter of the cell and 1 coarse cell.
FLOW_TRACK_RADIUS = 8.0


def has_tracks(batch: dict) -> bool:
    """Whether ``batch`` is supervised by sparse correspondences (``tracks0``) instead of a warp."""
    return "tracks0" in batch


def track_points(batch: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The valid tracks of a batch, flat: ``b_ids`` ``(K,)``, pixels in image 0 and 1 ``(K, 2)``."""
    b, k = batch["tracks_valid"].bool().nonzero(as_tuple=True)
    return b, batch["tracks0"][b, k].float(), batch["tracks1"][b, k].float()


def _pixel_index(pts: torch.Tensor, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Integer pixel (column, row) containing each point ``(K, 2)`` and whether it is inside ``h x w``."""
    finite = torch.isfinite(pts).all(-1)
    safe = torch.where(finite[:, None], pts, torch.full_like(pts, -1.0))
    idx = torch.floor(safe + 0.5).long()
    col, row = idx[:, 0], idx[:, 1]
    inside = finite & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    return col.clamp(0, w - 1), row.clamp(0, h - 1), inside


def _lookup(maps: torch.Tensor, b_ids: torch.Tensor, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest-pixel values of ``maps`` ``(B, H, W)`` at ``pts`` ``(K, 2)`` of pair ``b_ids`` ``(K,)``.

    Returns the values ``(K,)`` (arbitrary where outside) and the inside mask ``(K,)``.
    """
    col, row, inside = _pixel_index(pts, maps.shape[-2], maps.shape[-1])
    return maps[b_ids, row, col], inside


def _on_mask(mask: torch.Tensor | None, b_ids, pts, hw: tuple[int, int]) -> torch.Tensor:
    """Whether each point lies inside the image of size ``hw`` and on ``mask`` ``(B, H, W)`` (if given)."""
    if mask is None:
        return _pixel_index(pts, *hw)[2]
    values, inside = _lookup(mask, b_ids, pts)
    return inside & values.bool()


def warp_points_depth(
    pts: torch.Tensor,
    b_ids: torch.Tensor,
    depth_src: torch.Tensor,
    depth_dst: torch.Tensor,
    K_src: torch.Tensor,
    K_dst: torch.Tensor,
    T_src_to_dst: torch.Tensor,
    mask_src: torch.Tensor | None = None,
    mask_dst: torch.Tensor | None = None,
    depth_tol: float = 0.2,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp pixels of the source image into the destination image with depth and relative pose.

    Args:
        pts: ``(K, 2)`` source pixels (x, y); b_ids: ``(K,)`` pair index of each point.
        depth_src, depth_dst: ``(B, H, W)`` metres, 0 = unknown. K_src, K_dst: ``(B, 3, 3)``.
        T_src_to_dst: ``(B, 4, 4)`` with ``X_dst = T @ X_src``. mask_src, mask_dst: ``(B, H, W)`` bool.
        depth_tol: largest accepted ``|z_proj - depth_dst| / depth_dst`` (occlusion / consistency test).

    Returns:
        ``(K, 2)`` destination pixels (0 where not finite) and ``(K,)`` bool validity.
    """
    pts = pts.float()
    d_src, inside = _lookup(depth_src.float(), b_ids, pts)
    valid = inside & (d_src > 0) & _on_mask(mask_src, b_ids, pts, depth_src.shape[-2:])
    homog = torch.cat([pts, torch.ones_like(pts[:, :1])], dim=-1)  # (K, 3)
    rays = (torch.linalg.inv(K_src.float())[b_ids] @ homog[..., None])[..., 0]
    X_src = rays * d_src[:, None]
    T = T_src_to_dst.float()[b_ids]
    X_dst = (T[:, :3, :3] @ X_src[..., None])[..., 0] + T[:, :3, 3]
    z = X_dst[:, 2]
    proj = (K_dst.float()[b_ids] @ X_dst[..., None])[..., 0]
    in_front = z > 1e-6
    warped = proj[:, :2] / torch.where(in_front, z, torch.ones_like(z))[:, None]
    d_dst, inside_dst = _lookup(depth_dst.float(), b_ids, warped)
    consistent = (d_dst > 0) & ((z - d_dst).abs() < depth_tol * d_dst)
    valid = valid & in_front & inside_dst & consistent
    valid = valid & _on_mask(mask_dst, b_ids, warped, depth_dst.shape[-2:])
    warped = torch.where(torch.isfinite(warped), warped, torch.zeros_like(warped))
    return warped, valid


def warp_points_homography(
    pts: torch.Tensor,
    b_ids: torch.Tensor,
    H_src_to_dst: torch.Tensor,
    hw_src: tuple[int, int],
    hw_dst: tuple[int, int],
    mask_src: torch.Tensor | None = None,
    mask_dst: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp pixels ``(K, 2)`` of pair ``b_ids`` by ``H_src_to_dst`` ``(B, 3, 3)`` (pixel convention above).

    A point is valid when it lies on the source image/mask, maps to a positive homogeneous scale and
    lands inside the destination image ``hw_dst`` and on ``mask_dst``. Returns ``(K, 2)``, ``(K,)``.
    """
    pts = pts.float()
    homog = torch.cat([pts, torch.ones_like(pts[:, :1])], dim=-1).double()
    proj = (H_src_to_dst.double()[b_ids] @ homog[..., None])[..., 0]
    scale = proj[:, 2]
    ok = scale > 1e-12
    warped = (proj[:, :2] / torch.where(ok, scale, torch.ones_like(scale))[:, None]).float()
    valid = ok & _on_mask(mask_src, b_ids, pts, hw_src) & _on_mask(mask_dst, b_ids, warped, hw_dst)
    warped = torch.where(torch.isfinite(warped), warped, torch.zeros_like(warped))
    return warped, valid


def _image_hw(batch: dict, k: int) -> tuple[int, int]:
    """Height and width of image ``k`` of a batch (its mask, depth or image tensor)."""
    for key in (f"mask{k}", f"depth{k}", f"image{k}"):
        if key in batch:
            return tuple(batch[key].shape[-2:])
    raise KeyError(f"batch has no image{k}")


def warp_points(
    batch: dict, pts: torch.Tensor, b_ids: torch.Tensor, src: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp pixels ``(K, 2)`` of image ``src`` (0 or 1) of pairs ``b_ids`` into the other image.

    Dispatches on ``H_0to1`` in ``batch`` (homography) versus the depth path (``depth*``, ``K*``,
    ``T_*``). Returns destination pixels ``(K, 2)`` and validity ``(K,)``. Runs in fp32 (float64 for
    homographies) also under autocast: every ground truth goes through here.
    """
    with no_autocast(pts.device):
        return _warp_points(batch, pts, b_ids, src)


def _warp_points(batch: dict, pts: torch.Tensor, b_ids: torch.Tensor, src: int):
    dst = 1 - src
    mask_src, mask_dst = batch.get(f"mask{src}"), batch.get(f"mask{dst}")
    if "H_0to1" in batch:
        H = batch["H_0to1"].double()
        if src == 1:
            H = torch.linalg.inv(H)
        return warp_points_homography(
            pts, b_ids, H, _image_hw(batch, src), _image_hw(batch, dst), mask_src, mask_dst
        )
    return warp_points_depth(
        pts, b_ids, batch[f"depth{src}"], batch[f"depth{dst}"], batch[f"K{src}"], batch[f"K{dst}"],
        batch[f"T_{src}to{dst}"], mask_src, mask_dst,
    )


def _grid_centres(h: int, w: int, stride: int, batch_size: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel centres of every cell of an ``h x w`` grid for each pair: ``(B*h*w, 2)`` and ``(B*h*w,)`` ids."""
    centres = grid_to_pixel(grid_coordinates(h, w, device=device).reshape(-1, 2), stride)
    b_ids = torch.arange(batch_size, device=device).repeat_interleave(h * w)
    return centres.repeat(batch_size, 1), b_ids


def _cell_index(pts: torch.Tensor, hw: tuple[int, int], stride: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Row-major index of the stride-``stride`` cell containing each pixel ``(K, 2)``, and in-grid mask."""
    h, w = hw
    col, row, inside = _pixel_index(pixel_to_grid(pts, stride), h, w)
    return row * w + col, inside


def _batch_size(batch: dict) -> int:
    return batch["image0"].shape[0]


def _match_tensors(B: int, N: int, M: int, b_ids, i_ids, j_ids, dense: bool) -> dict:
    """``matches0`` ``(B, N)`` / ``matches1`` ``(B, M)`` (index of the matched cell or -1) and, with
    ``dense``, ``conf_matrix_gt`` ``(B, N, M)`` bool of one-to-one matches ``(b, i, j)`` ``(K,)``."""
    device = b_ids.device
    matches0 = torch.full((B, N), -1, dtype=torch.long, device=device)
    matches1 = torch.full((B, M), -1, dtype=torch.long, device=device)
    matches0[b_ids, i_ids] = j_ids
    matches1[b_ids, j_ids] = i_ids
    out = {"b_ids": b_ids, "i_ids": i_ids, "j_ids": j_ids, "matches0": matches0, "matches1": matches1}
    if dense:
        gt = torch.zeros(B, N, M, dtype=torch.bool, device=device)
        gt[b_ids, i_ids, j_ids] = True
        out["conf_matrix_gt"] = gt
    return out


def coarse_ground_truth(
    batch: dict,
    hw0_c: tuple[int, int],
    hw1_c: tuple[int, int],
    mask0_c: torch.Tensor | None = None,
    mask1_c: torch.Tensor | None = None,
    dense: bool = True,
) -> dict:
    """Mutual ground-truth coarse matches between the 1/8 grids of both images.

    The centre of every cell ``i`` of image 0 is warped into image 1 and falls in cell ``j``; the
    centre of every cell of image 1 is warped back. ``(i, j)`` is a match when both warps are valid,
    ``j``'s centre returns into cell ``i`` (mutual) and both cells are valid in ``mask0_c`` /
    ``mask1_c`` (padding cells never match).

    Args:
        batch: sample batch (docs/conventions.md). hw0_c, hw1_c: padded 1/8 grid sizes ``(H8, W8)``.
        mask0_c, mask1_c: ``(B, N)``, ``(B, M)`` bool valid cells (None: all cells valid).
        dense: also return the ``(B, N, M)`` bool matrix.

    Returns:
        dict with ``b_ids``, ``i_ids``, ``j_ids`` ``(K,)`` long; ``matches0`` ``(B, N)`` /
        ``matches1`` ``(B, M)`` long index of the matched cell or -1; ``warp0`` ``(B, N, 2)`` pixels in
        image 1 of the cell centres of image 0 with ``warp0_valid`` ``(B, N)`` (before the mutual
        test); ``conf_matrix_gt`` ``(B, N, M)`` bool when ``dense``.
    """
    if has_tracks(batch):
        return coarse_ground_truth_tracks(batch, hw0_c, hw1_c, mask0_c, mask1_c, dense)
    B = _batch_size(batch)
    device = batch["image0"].device
    N, M = hw0_c[0] * hw0_c[1], hw1_c[0] * hw1_c[1]
    pts0, b0 = _grid_centres(*hw0_c, COARSE_STRIDE, B, device)
    pts1, b1 = _grid_centres(*hw1_c, COARSE_STRIDE, B, device)
    w0, v0 = warp_points(batch, pts0, b0, src=0)
    w1, v1 = warp_points(batch, pts1, b1, src=1)
    j_of_i, in1 = _cell_index(w0, hw1_c, COARSE_STRIDE)
    i_of_j, in0 = _cell_index(w1, hw0_c, COARSE_STRIDE)
    v0, v1 = (v0 & in1).view(B, N), (v1 & in0).view(B, M)
    j_of_i, i_of_j = j_of_i.view(B, N), i_of_j.view(B, M)
    if mask0_c is not None:
        v0 = v0 & mask0_c.bool()
        v1 = v1 & torch.gather(mask0_c.bool(), 1, i_of_j)
    if mask1_c is not None:
        v1 = v1 & mask1_c.bool()
        v0 = v0 & torch.gather(mask1_c.bool(), 1, j_of_i)
    back = torch.gather(i_of_j, 1, j_of_i)  # (B, N): cell of image 0 reached by going i -> j -> back
    back_valid = torch.gather(v1, 1, j_of_i)
    arange_n = torch.arange(N, device=device)[None]
    mutual = v0 & back_valid & (back == arange_n)
    b_ids, i_ids = mutual.nonzero(as_tuple=True)
    out = _match_tensors(B, N, M, b_ids, i_ids, j_of_i[b_ids, i_ids], dense)
    out.update(warp0=w0.view(B, N, 2), warp0_valid=v0)
    return out


def flow_ground_truth(batch: dict, hw0_c: tuple[int, int], hw1_c: tuple[int, int]) -> dict:
    """Ground-truth flow at 1/32 in both directions, in the other image's 1/8 grid coordinates.

    For each 1/32 cell of image 0 (centre pixel ``32 c + 15.5``) the warped point in image 1 is
    expressed as ``u = (p - 3.5) / 8``; likewise from image 1 to image 0. ``hw*_c`` are the padded 1/8
    grid sizes (multiples of 4), so the 1/32 grids are ``(H8 / 4, W8 / 4)``.

    Returns ``flow0`` ``(B, H32_0, W32_0, 2)``, ``valid0`` ``(B, H32_0, W32_0)`` bool, ``flow1``,
    ``valid1`` for image 1; invalid entries hold 0. With sparse tracks, see
    :func:`flow_ground_truth_tracks`.
    """
    if has_tracks(batch):
        return flow_ground_truth_tracks(batch, hw0_c, hw1_c)
    B = _batch_size(batch)
    device = batch["image0"].device
    ratio = FLOW_STRIDE // COARSE_STRIDE
    out = {}
    for src, hw in ((0, hw0_c), (1, hw1_c)):
        h32, w32 = hw[0] // ratio, hw[1] // ratio
        pts, b_ids = _grid_centres(h32, w32, FLOW_STRIDE, B, device)
        warped, valid = warp_points(batch, pts, b_ids, src=src)
        flow = pixel_to_grid(warped, COARSE_STRIDE) * valid[:, None]
        out[f"flow{src}"] = flow.view(B, h32, w32, 2)
        out[f"valid{src}"] = valid.view(B, h32, w32)
    return out


def fine_ground_truth(
    batch: dict, b_ids: torch.Tensor, keypoints0: torch.Tensor, center1: torch.Tensor, radius: float = 4.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fine offsets ``(warp(keypoints0) - center1) / radius`` for coarse matches of pairs ``b_ids``.

    Args:
        keypoints0, center1: ``(K, 2)`` pixels (cell centre in image 0, cell centre in image 1), as
            returned by ``model.refine``. radius: ``R = model.fine_radius_px`` (4 px).

    Returns:
        ``offset_gt`` ``(K, 2)`` and ``valid`` ``(K,)``: the warp is valid and ``max |offset_gt| < 1``.
    """
    warped, valid = warp_points(batch, keypoints0.detach().float(), b_ids, src=0)
    offset, near = fine_offsets(warped, center1, radius)
    return offset, valid & near


# --------------------------------------------------------------------------------------------
# Sparse correspondences (real footage: COLMAP tracks, no depth)
# --------------------------------------------------------------------------------------------


def coarse_ground_truth_tracks(
    batch: dict,
    hw0_c: tuple[int, int],
    hw1_c: tuple[int, int],
    mask0_c: torch.Tensor | None = None,
    mask1_c: torch.Tensor | None = None,
    dense: bool = True,
) -> dict:
    """Coarse matches from sparse tracks: the cell of each track's end in image 0 matches the cell of
    its end in image 1.

    A cell whose tracks point to different cells of the other image is ambiguous and left out (on
    both sides), so the matches are one-to-one. Only the rows and columns of matched cells are known:
    every other entry of such a row or column is a negative, and entries of two cells without a track
    are unknown (a matcher may rightly match textureless cells that SIFT never tracked).

    Returns the dict of :func:`coarse_ground_truth` (``warp0`` is 0 and ``warp0_valid`` False: there is
    no warp of cell centres) plus ``conf_weight`` ``(B, N, M)`` bool (the known entries; only with
    ``dense``) and, per match, ``track0`` / ``track1`` ``(K, 2)``: the pixels of one of its tracks
    (the one listed first), where the fine stage is supervised.
    """
    B = _batch_size(batch)
    device = batch["image0"].device
    N, M = hw0_c[0] * hw0_c[1], hw1_c[0] * hw1_c[1]
    b, p0, p1 = track_points(batch)
    i, in0 = _cell_index(p0, hw0_c, COARSE_STRIDE)
    j, in1 = _cell_index(p1, hw1_c, COARSE_STRIDE)
    ok = in0 & in1
    if mask0_c is not None:
        ok = ok & mask0_c.bool()[b, i]
    if mask1_c is not None:
        ok = ok & mask1_c.bool()[b, j]
    b, i, j, p0, p1 = b[ok], i[ok], j[ok], p0[ok], p1[ok]
    pair = (b * N + i) * M + j
    uniq, inverse = torch.unique(pair, return_inverse=True)
    row = torch.div(uniq, M, rounding_mode="floor")  # b * N + i
    col = torch.div(uniq, N * M, rounding_mode="floor") * M + uniq % M  # b * M + j
    one_to_one = (torch.bincount(row, minlength=B * N)[row] == 1) & (
        torch.bincount(col, minlength=B * M)[col] == 1
    )
    first = torch.full((uniq.numel(),), pair.numel(), dtype=torch.long, device=device)
    first = first.scatter_reduce(0, inverse, torch.arange(pair.numel(), device=device), reduce="amin")
    first = first[one_to_one]
    out = _match_tensors(B, N, M, b[first], i[first], j[first], dense)
    out.update(
        warp0=torch.zeros(B, N, 2, device=device),
        warp0_valid=torch.zeros(B, N, dtype=torch.bool, device=device),
        track0=p0[first],
        track1=p1[first],
    )
    if dense:
        out["conf_weight"] = (out["matches0"] >= 0)[:, :, None] | (out["matches1"] >= 0)[:, None, :]
    return out


def flow_ground_truth_tracks(batch: dict, hw0_c: tuple[int, int], hw1_c: tuple[int, int]) -> dict:
    """1/32 flow from sparse tracks (the output of :func:`flow_ground_truth`).

    A 1/32 cell centre ``c`` of the source image takes the nearest track ``(x_src, x_dst)`` within
    :data:`FLOW_TRACK_RADIUS` pixels and the flow ``x_dst + (c - x_src)`` (the track's displacement
    carried over), in the other image's 1/8 grid coordinates; cells without such a track are invalid.
    A sample whose ``track_flow`` is False (``RealTracksDataset(flow=False)``) gets no valid cell, so
    ``L_flow`` ignores it.
    """
    B = _batch_size(batch)
    device = batch["image0"].device
    ratio = FLOW_STRIDE // COARSE_STRIDE
    valid_t = batch["tracks_valid"].bool()
    if "track_flow" in batch:
        valid_t = valid_t & batch["track_flow"].bool().reshape(B, 1).to(valid_t.device)
    out = {}
    for src, hw in ((0, hw0_c), (1, hw1_c)):
        h32, w32 = hw[0] // ratio, hw[1] // ratio
        centres = grid_to_pixel(grid_coordinates(h32, w32, device=device).reshape(-1, 2), FLOW_STRIDE)
        flow = torch.zeros(B, h32 * w32, 2, device=device)
        valid = torch.zeros(B, h32 * w32, dtype=torch.bool, device=device)
        for k in range(B):
            t_src = batch[f"tracks{src}"][k][valid_t[k]].float()
            t_dst = batch[f"tracks{1 - src}"][k][valid_t[k]].float()
            if t_src.shape[0] == 0:
                continue
            dist, nn = torch.cdist(centres, t_src).min(dim=1)
            valid[k] = dist <= FLOW_TRACK_RADIUS
            flow[k] = pixel_to_grid(t_dst[nn] + (centres - t_src[nn]), COARSE_STRIDE) * valid[k, :, None]
        out[f"flow{src}"] = flow.view(B, h32, w32, 2)
        out[f"valid{src}"] = valid.view(B, h32, w32)
    return out


def fine_offsets(
    target1: torch.Tensor, center1: torch.Tensor, radius: float = 4.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fine offsets ``(target1 - center1) / radius`` and where they are supervised.

    Args: target1: ``(K, 2)`` true image-1 pixels of the refined source points (a warp, or a track's
    image-1 end when the refiner is queried at its image-0 end, ``model.refine(..., keypoints0=)``);
    center1: ``(K, 2)`` the matched cells' centres. Returns ``offset_gt`` ``(K, 2)`` and ``valid``
    ``(K,)``: finite and ``max |offset_gt| < 1`` (inside the target window).
    """
    offset = (target1.float() - center1.detach().float()) / radius
    return offset, torch.isfinite(offset).all(-1) & (offset.abs().amax(-1) < 1.0)


def epipolar_line_distance(
    pts0: torch.Tensor, pts1: torch.Tensor, b_ids: torch.Tensor, batch: dict
) -> torch.Tensor:
    """Distance in pixels ``(K,)`` of each ``pts1`` from the epipolar line of ``pts0`` in image 1
    (:func:`epipolar_lines`, :func:`line_distance`). Only ``pts1`` moves when the refiner moves a
    match, so this one-sided distance is its residual."""
    return line_distance(epipolar_lines(pts0, b_ids, batch), pts1)


def line_distance(line: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Distance in pixels ``(K,)`` of points ``(K, 2)`` from lines ``(K, 3)``: ``|x^T l| / ||l_{1:2}||``
    (fp32 under autocast)."""
    with no_autocast(pts.device):
        x = torch.cat([pts.float(), torch.ones_like(pts[:, :1]).float()], -1)
        return (x * line).sum(-1).abs() / line[:, :2].norm(dim=-1).clamp(min=1e-12)


def epipolar_lines(pts0: torch.Tensor, b_ids: torch.Tensor, batch: dict) -> torch.Tensor:
    """Epipolar lines ``l = F x0`` ``(K, 3)`` in image 1 of ``pts0`` ``(K, 2)`` of image 0, with
    ``F = K1^-T [t]_x R K0^-1`` from the batch's ``K0``, ``K1`` ``(B, 3, 3)`` and ``T_0to1``
    ``(B, 4, 4)`` of each point's pair ``b_ids``. Computed in fp32 under autocast."""
    with no_autocast(pts0.device):
        T = batch["T_0to1"].float()[b_ids]
        R, t = T[:, :3, :3], T[:, :3, 3]
        zero = torch.zeros_like(t[:, 0])
        tx = torch.stack([
            torch.stack([zero, -t[:, 2], t[:, 1]], -1),
            torch.stack([t[:, 2], zero, -t[:, 0]], -1),
            torch.stack([-t[:, 1], t[:, 0], zero], -1),
        ], dim=1)
        K0inv = torch.linalg.inv(batch["K0"].float())[b_ids]
        K1invT = torch.linalg.inv(batch["K1"].float())[b_ids].transpose(1, 2)
        F = K1invT @ tx @ R @ K0inv
        x0 = torch.cat([pts0.float(), torch.ones_like(pts0[:, :1]).float()], -1)
        return (F @ x0[..., None])[..., 0]
