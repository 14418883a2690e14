"""Figures (matplotlib, Agg backend): matches coloured by confidence, and the paper's views of the
affine target patches and the selective-fusion score.

All drawing is in original-image pixels (docs/conventions.md), so the figures overlay the images as
stored on disk.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import UserError
from .io import atomic_output, check_output_path, read_image_file, to_gray_float

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .inference.matcher import MatchResult

#: Coarse-grid stride and affine window side (in 1/8 cells) of the model's intermediates.
COARSE_STRIDE = 8


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def display_image(image: Any) -> np.ndarray:
    """Path / array / tensor -> ``(H, W, 3)`` float RGB in ``[0, 1]`` for display (gray is repeated)."""
    if isinstance(image, str | os.PathLike):
        array = read_image_file(image)
        if array.ndim == 3 and array.shape[2] >= 3:
            rgb = array[..., :3]
            scale = 65535.0 if rgb.dtype == np.uint16 else 255.0 if rgb.dtype == np.uint8 else 1.0
            return np.clip(rgb.astype(np.float32) / scale, 0, 1)
        image = array
    elif isinstance(image, np.ndarray) and image.ndim == 3 and image.shape[2] in (3, 4):
        rgb = image[..., :3]
        scale = 65535.0 if rgb.dtype == np.uint16 else 255.0 if rgb.dtype == np.uint8 else 1.0
        return np.clip(rgb.astype(np.float32) / scale, 0, 1)
    gray = to_gray_float(image)
    return np.repeat(gray[..., None], 3, axis=2)


def check_figure_path(path: str | os.PathLike) -> Path:
    """UserError unless ``path`` is writable and its extension is a format matplotlib can save."""
    target = check_output_path(path)
    suffix = target.suffix.lower().lstrip(".")
    supported = _supported_formats()
    if suffix not in supported:
        raise UserError(
            f"cannot save a figure as {target.name!r}: use one of .{', .'.join(sorted(supported))}"
        )
    return target


def _supported_formats() -> set[str]:
    plt = _pyplot()
    fig = plt.figure()
    try:
        return set(fig.canvas.get_supported_filetypes())
    finally:
        plt.close(fig)


def save_figure(fig: Figure, path: str | os.PathLike, dpi: int = 110) -> None:
    """Save atomically (format from the extension) and close the figure."""
    target = check_figure_path(path)
    plt = _pyplot()
    try:
        with atomic_output(target) as tmp:
            fig.savefig(tmp, format=target.suffix.lower().lstrip("."), dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)


def _side_by_side(img0: np.ndarray, img1: np.ndarray, gap: int) -> tuple[np.ndarray, float]:
    h = max(img0.shape[0], img1.shape[0])
    canvas = np.ones((h, img0.shape[1] + gap + img1.shape[1], 3), np.float32)
    canvas[: img0.shape[0], : img0.shape[1]] = img0
    canvas[: img1.shape[0], img0.shape[1] + gap :] = img1
    return canvas, float(img0.shape[1] + gap)


def plot_matches(
    image0: Any,
    image1: Any,
    result: MatchResult,
    path: str | os.PathLike | None = None,
    max_lines: int = 1500,
    title: str | None = None,
    cmap: str = "viridis",
    dpi: int = 110,
) -> Figure:
    """Images side by side, one line per match coloured by confidence (RANSAC outliers in red).

    At most ``max_lines`` matches are drawn (a fixed random subset, so the figure is repeatable).
    Saves to ``path`` when given; returns the figure (closed if saved).
    """
    plt = _pyplot()
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize

    img0, img1 = display_image(image0), display_image(image1)
    gap = max(8, img0.shape[1] // 50)
    canvas, x_off = _side_by_side(img0, img1, gap)
    k0 = np.asarray(result.keypoints0, np.float64).reshape(-1, 2)
    k1 = np.asarray(result.keypoints1, np.float64).reshape(-1, 2)
    conf = np.asarray(result.confidence, np.float64).reshape(-1)
    inl = None if result.inliers is None else np.asarray(result.inliers, bool)
    n = len(k0)
    shown = np.arange(n)
    if n > max_lines:
        shown = np.sort(np.random.default_rng(0).choice(n, max_lines, replace=False))

    height, width = canvas.shape[:2]
    fig_w = 12.0
    fig, ax = plt.subplots(figsize=(fig_w, max(2.5, fig_w * height / width + 0.6)))
    ax.imshow(canvas, interpolation="nearest")
    ax.set_axis_off()
    norm = Normalize(0.0, 1.0)
    colormap = plt.get_cmap(cmap)
    segments = np.stack([k0[shown], k1[shown] + [x_off, 0.0]], axis=1)
    colors = colormap(norm(conf[shown]))
    widths = np.full(len(shown), 0.8)
    if inl is not None:
        out = ~inl[shown]
        colors[out] = (0.9, 0.1, 0.1, 0.5)
        widths[out] = 0.5
    ax.add_collection(LineCollection(segments, colors=colors, linewidths=widths))
    ax.scatter(
        segments[:, :, 0].ravel(),
        segments[:, :, 1].ravel(),
        s=1.5,
        c=np.repeat(colors, 2, axis=0),
        linewidths=0,
    )
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=colormap)
    fig.colorbar(sm, ax=ax, fraction=0.025, pad=0.01, label="confidence")
    text = title or f"{n} matches"
    if inl is not None:
        text += f", {int(inl.sum())} {result.geometry} inliers (outliers red)"
    if len(shown) < n:
        text += f", {len(shown)} drawn"
    ax.set_title(text)
    if path is not None:
        save_figure(fig, path, dpi=dpi)
    return fig


def window_quads(affine: np.ndarray, window: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Source squares and their affine images for every window.

    Args:
        affine: ``(h, w, 2, 3)``: window ``(r, c)`` covers 1/8 cells rows ``window*r ..`` and columns
            ``window*c ..`` of image 0 and maps image-0 1/8-grid coords to image-1 1/8-grid coords.
    Returns:
        ``(src, dst)`` each ``(h, w, 4, 2)``: the window's corners (cell edges, i.e. centres +- 0.5) in
        image-0 grid coordinates and their images in image-1 grid coordinates, in the order
        top-left, top-right, bottom-right, bottom-left.
    """
    h, w = affine.shape[:2]
    cols, rows = np.meshgrid(np.arange(w), np.arange(h))
    x0, y0 = window * cols - 0.5, window * rows - 0.5
    x1, y1 = x0 + window, y0 + window
    src = np.stack(
        [np.stack([x0, y0], -1), np.stack([x1, y0], -1), np.stack([x1, y1], -1), np.stack([x0, y1], -1)],
        axis=2,
    )
    dst = np.einsum("hwij,hwkj->hwki", affine[..., :2], src) + affine[..., None, :, 2]
    return src, dst


def _grid_to_original(g: np.ndarray, scale: tuple[float, float]) -> np.ndarray:
    pixels = g * COARSE_STRIDE + (COARSE_STRIDE - 1) / 2.0
    return (pixels + 0.5) * np.asarray(scale) - 0.5


def select_windows(result: MatchResult, count: int, block: int = -1, window: int = 4) -> np.ndarray:
    """``(n, 2)`` (row, col) of up to ``count`` windows wholly inside image 0, chosen by flow certainty
    (lowest ``log sigma_x + log sigma_y`` of block ``block``) and spread over the image: the window
    grid is cut into about ``count`` regions, the most certain window of each region is taken first,
    then the most certain of the rest. Returned most certain first."""
    inter = _block(result, block)
    affine, log_sigma = inter["affine0"], inter.get("log_sigma0")
    h, w = affine.shape[:2]
    wn, hn = result.network_size0
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    inside = ((rows + 1) * window * COARSE_STRIDE <= hn) & ((cols + 1) * window * COARSE_STRIDE <= wn)
    if log_sigma is not None:
        ls = log_sigma.sum(-1)
        ri = np.minimum(rows * ls.shape[0] // h, ls.shape[0] - 1)
        ci = np.minimum(cols * ls.shape[1] // w, ls.shape[1] - 1)
        uncertainty = ls[ri, ci]
    else:
        uncertainty = np.zeros((h, w))
    flat = np.where(inside.ravel())[0]
    order = flat[np.argsort(uncertainty.ravel()[flat], kind="stable")]
    if count < len(order):
        ry = max(1, round(np.sqrt(count * h / w)))
        rx = max(1, count // ry)
        region = (rows.ravel() * ry // h) * rx + cols.ravel() * rx // w
        _, first = np.unique(region[order], return_index=True)  # best window of each region
        leaders = order[np.sort(first)]
        rest = order[~np.isin(order, leaders)]
        chosen = np.concatenate([leaders, rest])[:count]
        order = chosen[np.argsort(uncertainty.ravel()[chosen], kind="stable")]
    return np.stack([order // w, order % w], axis=1)


def _block(result: MatchResult, block: int) -> dict[str, np.ndarray]:
    if not result.intermediates:
        raise UserError("no intermediates in this result: match with return_intermediates=True")
    try:
        inter = result.intermediates[block]
    except IndexError:
        raise UserError(f"block {block} out of range ({len(result.intermediates)} cross blocks)") from None
    if "affine0" not in inter:
        raise UserError(
            "this model has no affine local attention (use_local_attention=False): nothing to draw"
        )
    return inter


def plot_affine(
    image0: Any,
    image1: Any,
    result: MatchResult,
    path: str | os.PathLike | None = None,
    num_windows: int = 24,
    block: int = -1,
    window: int = 4,
    dpi: int = 110,
) -> Figure:
    """The paper's views: the most certain 4x4-cell windows of image 0 (top left) and their affine
    target patches on image 1 (top right), same colour per window; the selective-fusion score ``p2``
    (the weight of the local message) over each image (bottom). ``block`` picks the cross block."""
    plt = _pyplot()
    from matplotlib.patches import Polygon

    inter = _block(result, block)
    img0, img1 = display_image(image0), display_image(image1)
    src, dst = window_quads(inter["affine0"], window)
    chosen = select_windows(result, num_windows, block, window)
    colors = plt.get_cmap("tab20")(np.arange(len(chosen)) % 20)

    aspect = max(img0.shape[0] / img0.shape[1], img1.shape[0] / img1.shape[1])
    fig, axes = plt.subplots(2, 2, figsize=(12, 2 * 6 * aspect + 1.2))
    for ax, img, title in (
        (axes[0, 0], img0, "image 0: most certain windows"),
        (axes[0, 1], img1, "image 1: affine target patches"),
    ):
        ax.imshow(img, interpolation="nearest")
        ax.set_title(title)
    for color, (r, c) in zip(colors, chosen, strict=True):
        for ax, quad, scale in (
            (axes[0, 0], src[r, c], result.scale0),
            (axes[0, 1], dst[r, c], result.scale1),
        ):
            ax.add_patch(
                Polygon(_grid_to_original(quad, scale), closed=True, fill=False, edgecolor=color, lw=1.5)
            )
    for ax, img in ((axes[0, 0], img0), (axes[0, 1], img1)):
        ax.set_xlim(-0.5, img.shape[1] - 0.5)
        ax.set_ylim(img.shape[0] - 0.5, -0.5)

    for ax, img, key, scale, size in (
        (axes[1, 0], img0, "fusion0", result.scale0, result.network_size0),
        (axes[1, 1], img1, "fusion1", result.scale1, result.network_size1),
    ):
        ax.imshow(img.mean(-1), cmap="gray", interpolation="nearest")
        if key in inter and size is not None:
            fusion = inter[key]
            rows = -(-size[1] // COARSE_STRIDE)
            cols = -(-size[0] // COARSE_STRIDE)
            fusion = fusion[:rows, :cols]
            extent = (
                -0.5,
                cols * COARSE_STRIDE * scale[0] - 0.5,
                rows * COARSE_STRIDE * scale[1] - 0.5,
                -0.5,
            )
            im = ax.imshow(
                fusion, cmap="magma", vmin=0.0, vmax=1.0, alpha=0.6, extent=extent, interpolation="nearest"
            )
            fig.colorbar(im, ax=ax, fraction=0.03, pad=0.01, label="fusion score p2 (local weight)")
            ax.set_title(f"selective fusion, image {key[-1]}: mean p2 = {float(fusion.mean()):.2f}")
        else:
            ax.set_title(f"image {key[-1]}: no fusion score in this model")
        ax.set_xlim(-0.5, img.shape[1] - 0.5)
        ax.set_ylim(img.shape[0] - 0.5, -0.5)
    for ax in axes.ravel():
        ax.set_axis_off()
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path, dpi=dpi)
    return fig
