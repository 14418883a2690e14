"""Two-pass matching with a global prewarp (affineformer.inference.prewarp): the fits recover known
transforms, the gate and the degeneracy checks, the warp's pixel geometry, and matches mapped back to a
pair whose homography is known."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from affineformer.errors import UserError
from affineformer.geometry import apply_homography, homography_transfer_error
from affineformer.inference import prewarp
from affineformer.model import model_config

ASSETS = Path(__file__).resolve().parents[1] / "src" / "affineformer" / "assets"


def similarity(angle_deg: float, scale: float, tx: float, ty: float) -> np.ndarray:
    a = np.deg2rad(angle_deg)
    c, s = scale * np.cos(a), scale * np.sin(a)
    return np.array([[c, -s, tx], [s, c, ty], [0.0, 0.0, 1.0]])


def correspondences(T: np.ndarray, n: int = 200, outliers: int = 40, seed: int = 0):
    rng = np.random.default_rng(seed)
    k0 = rng.uniform([0, 0], [640, 480], size=(n, 2))
    k1 = apply_homography(T, k0)[0]
    k1[:outliers] = rng.uniform([0, 0], [640, 480], size=(outliers, 2))  # 20 % gross outliers
    return k0, k1


@pytest.mark.parametrize(
    ("mode", "T"),
    [
        ("similarity", similarity(35.0, 1.7, 40.0, -25.0)),
        ("affine", np.array([[1.3, 0.2, 12.0], [-0.1, 0.8, 30.0], [0.0, 0.0, 1.0]])),
        ("homography", np.array([[0.9, 0.1, 20.0], [-0.05, 1.1, 5.0], [2e-4, -1e-4, 1.0]])),
    ],
)
def test_fit_recovers_a_known_transform_despite_outliers(mode, T):
    k0, k1 = correspondences(T)
    est = prewarp.fit_transform(k0, k1, mode)
    assert est is not None
    np.testing.assert_allclose(est / est[2, 2], T, rtol=1e-6, atol=1e-6)


def test_fit_needs_enough_matches_and_a_known_mode():
    k0, k1 = correspondences(similarity(10, 1.2, 0, 0), n=prewarp.MIN_MATCHES - 1, outliers=0)
    assert prewarp.fit_transform(k0, k1, "similarity") is None
    with pytest.raises(ValueError, match="unknown prewarp mode"):
        prewarp.fit_transform(k0, k1, "none")


def test_jacobian_matches_finite_differences():
    T = np.array([[0.9, 0.1, 20.0], [-0.05, 1.1, 5.0], [8e-4, -5e-4, 1.0]])
    p, eps = np.array([200.0, 150.0]), 1e-4
    num = np.stack(
        [(apply_homography(T, p + d)[0][0] - apply_homography(T, p - d)[0][0]) / (2 * eps)
         for d in (np.array([eps, 0.0]), np.array([0.0, eps]))],
        axis=1,
    )
    np.testing.assert_allclose(prewarp.jacobian(T, p), num, rtol=1e-6)


def test_deformation_ignores_translation_and_measures_zoom():
    assert prewarp.deformation_px(similarity(0, 1.0, 55.0, -12.0), 640, 480) == pytest.approx(0.0, abs=1e-9)
    half_diagonal = np.hypot(639, 479) / 2
    zoomed = prewarp.deformation_px(similarity(0, 1.5, 3.0, 4.0), 640, 480)
    assert zoomed == pytest.approx(0.5 * half_diagonal)


def test_usable_gates_small_and_rejects_degenerate_transforms():
    assert not prewarp.usable(None, 640, 480)
    assert not prewarp.usable(similarity(0.5, 1.0, 30, 0), 640, 480)  # about 2 px at the corners
    assert prewarp.usable(similarity(30, 1.0, 0, 0), 640, 480)
    assert not prewarp.usable(np.diag([-1.0, 1.0, 1.0]), 640, 480)  # a mirror
    assert not prewarp.usable(similarity(0, 10.0, 0, 0), 640, 480)  # beyond MAX_SCALE
    # the line at infinity (w = 0) runs through the image
    assert not prewarp.usable(np.array([[1.0, 0, 0], [0, 1.0, 0], [-1 / 320, 0, 1.0]]), 640, 480)


def test_warp_moves_a_dot_to_its_mapped_pixel_and_masks_the_outside():
    image = torch.zeros(1, 1, 64, 96)
    image[0, 0, 20, 30] = 1.0  # pixel (x=30, y=20)
    T = similarity(90.0, 2.0, 70.0, 0.0)  # x' = 70 - 2y, y' = 2x
    out, valid = prewarp.warp(image, torch.ones(1, 64, 96, dtype=torch.bool), T, (128, 96))
    y, x = np.unravel_index(int(out[0, 0].argmax()), (128, 96))
    assert (x, y) == (30, 60) and float(out[0, 0, y, x]) == pytest.approx(1.0, abs=1e-4)
    src = apply_homography(np.linalg.inv(T), np.array([[5.0, 100.0], [80.0, 100.0]]))[0]
    assert 0 <= src[0, 0] <= 95 and 0 <= src[0, 1] <= 63 and bool(valid[0, 100, 5])
    assert not (0 <= src[1, 1] <= 63) and not bool(valid[0, 100, 80])


def test_warp_masks_what_lies_beyond_the_horizon():
    """The destination columns x >= 50 come from beyond the horizon of this projective map (their
    source has w <= 0): masked, and no non-finite value reaches the image."""
    T = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1 / 50, 0.0, 1.0]])  # inverse: w = 1 - x / 50
    out, valid = prewarp.warp(torch.rand(1, 1, 64, 96), torch.ones(1, 64, 96, dtype=torch.bool), T, (64, 96))
    assert bool(torch.isfinite(out).all())
    assert not bool(valid[0, :, 50:].any()) and bool(valid[0, :30, :20].all())
    assert float(out[0, 0, :, 50:].abs().max()) == 0.0


def test_the_network_has_no_prewarp():
    """The prewarp is a strategy of the matcher layer: the network's config does not know it."""
    with pytest.raises(UserError, match="unknown model option"):
        model_config("light", prewarp="homography")


@pytest.fixture(scope="module")
def rotated_pair():
    """sample0.jpg (a held-out photo; a test, not a measurement) and its view rotated by 40 degrees and
    zoomed x1.6 about the centre: far outside the rotation the matcher was trained on."""
    img = cv2.imread(str(ASSETS / "sample0.jpg"), cv2.IMREAD_GRAYSCALE)[::2, ::2]  # 320 x 240
    h, w = img.shape
    c = np.array([[1, 0, (w - 1) / 2], [0, 1, (h - 1) / 2], [0, 0, 1.0]])
    H = c @ similarity(40.0, 1.6, 0, 0) @ np.linalg.inv(c)
    warped = cv2.warpPerspective(img, H, (w, h), flags=cv2.INTER_LINEAR)
    return img.astype(np.float32) / 255, warped.astype(np.float32) / 255, H


@pytest.mark.parametrize("reverse", [False, True])
def test_rematch_maps_second_pass_matches_back_into_the_original_images(rotated_pair, reverse):
    """Both branches (image 0 or image 1 warped); the shipped weights (the test checks the geometry of
    mapping back: a wrong direction would put the matches tens of pixels off)."""
    from affineformer import Matcher

    a, b, H = rotated_pair
    if reverse:
        a, b, H = b, a, np.linalg.inv(H)
    # fp32: the batching check below is exact there (bf16 kernels may round differently per batch size)
    # the single pass without the overlap check (it finds too few verified matches on this pair)
    single = Matcher("light", device="cpu", max_size=0, prewarp="none", precision="fp32", min_verified=0)
    first = single.match(a, b)
    two = Matcher("light", device="cpu", max_size=0, prewarp="similarity", precision="fp32")
    second = two.match(a, b)
    err1 = homography_transfer_error(H, first.keypoints0, first.keypoints1)
    err2 = homography_transfer_error(H, second.keypoints0, second.keypoints1)
    assert len(err2) > len(err1) and np.mean(err2 < 3) > 0.8
    assert np.mean(err2 < 3) * len(err2) > np.mean(err1 < 3) * len(err1)
    # batching: the same pair twice in one batch gives that pair's matches twice (the same coarse
    # matches; the refinement reads both pairs' maps in one stacked call, whose normalised positions
    # round differently: 1e-4 px)
    for res in two.match_batch([(a, b), (a.copy(), b.copy())], batch_size=2):
        np.testing.assert_allclose(res.keypoints0, second.keypoints0, atol=1e-3, rtol=0)
        np.testing.assert_allclose(res.keypoints1, second.keypoints1, atol=1e-3, rtol=0)


def test_rematch_keeps_the_first_pass_when_nothing_needs_warping(rotated_pair):
    from affineformer import Matcher

    a, _, _ = rotated_pair
    first = Matcher("light", device="cpu", max_size=0, prewarp="none").match(a, a.copy())
    second = Matcher("light", device="cpu", max_size=0, prewarp="homography").match(a, a.copy())
    assert len(first) > 100
    for k, v in first.arrays().items():
        np.testing.assert_array_equal(v, second.arrays()[k])


def test_rematch_runs_the_network_once_more_on_the_warped_pair(rotated_pair):
    """``rematch`` over the bare network: one extra call, on a warped image with its validity mask,
    and keypoints mapped back into the given images."""
    from affineformer import build_model

    a, b, H = rotated_pair
    network = build_model("light")
    calls = []

    def counted(batch):
        calls.append({k: v.shape for k, v in batch.items()})
        return network(batch)

    t0, t1 = torch.from_numpy(a)[None, None], torch.from_numpy(b)[None, None]
    with torch.inference_mode():
        first = network({"image0": t0, "image1": t1})
        second = prewarp.rematch(counted, t0, t1, first, "similarity")
    assert second is not None and len(calls) == 1 and set(calls[0]) == {"image0", "image1", "mask0", "mask1"}
    err = homography_transfer_error(H, second["keypoints0"].numpy(), second["keypoints1"].numpy())
    assert np.mean(err < 3) > 0.8
    assert prewarp.rematch(counted, t0, t1, first, "none") is None and len(calls) == 1


def test_second_pass_reuses_the_unwarped_images_backbone_features(rotated_pair):
    """Given the first pass's backbone outputs, the second pass runs the backbone on the warped image
    only, with the same matches as without them."""
    from affineformer import build_model

    a, b, _ = rotated_pair
    network = build_model("light")
    t0, t1 = torch.from_numpy(a)[None, None], torch.from_numpy(b)[None, None]
    runs = []
    network.backbone.register_forward_hook(lambda module, args, out: runs.append(args[0].shape[0]))
    with torch.inference_mode():
        first = network({"image0": t0, "image1": t1}, return_features=True)
        assert runs == [2]  # both images in one batched call
        plain = prewarp.rematch(network, t0, t1, first, "similarity")
        assert runs == [2, 2]  # the warped pair (same sizes), both images again
        reused = prewarp.rematch(
            network, t0, t1, first, "similarity", features=(first["features0"], first["features1"])
        )
        assert runs == [2, 2, 1]  # the warped image only
    for k in plain:
        assert torch.equal(plain[k], reused[k])


def test_matcher_prewarp_on_padded_images_and_its_errors(rotated_pair):
    """Through the Matcher, whose batches are padded to a multiple of 32 with validity masks (240 -> 256
    rows): the second pass runs on the pair at its own size, so the padding stays out of it."""
    from affineformer import Matcher

    a, b, H = rotated_pair
    res = Matcher("light", device="cpu", max_size=0, prewarp="similarity").match(a, b)
    err = homography_transfer_error(H, res.keypoints0, res.keypoints1)
    assert len(err) > 200 and np.mean(err < 3) > 0.8
    assert res.keypoints1[:, 1].max() <= 239
    with pytest.raises(UserError, match="prewarp must be one of"):
        Matcher("light", weights=None, device="cpu", prewarp="perspective")


def test_first_pass_at_reduced_resolution(rotated_pair):
    """``first_pass_scale=0.5``: the gate decides on a half-size first pass. A pair rotated by 30 degrees
    and zoomed x1.4 is warped (its output is the full-resolution second pass, right to 3 px); a pair
    that needs no warp returns exactly the full-resolution single pass; the network saw the half-size
    pair first. (At 40 degrees and x1.6, ``rotated_pair``, the half-size pass finds too few matches
    that one similarity explains, so that pair is not warped: the cost of a smaller first pass.)"""
    from affineformer import Matcher

    a = rotated_pair[0]
    h, w = a.shape
    c = np.array([[1, 0, (w - 1) / 2], [0, 1, (h - 1) / 2], [0, 0, 1.0]])
    H = c @ similarity(30.0, 1.4, 0, 0) @ np.linalg.inv(c)
    b = cv2.warpPerspective(a, H, (w, h), flags=cv2.INTER_LINEAR)
    m = Matcher("light", device="cpu", max_size=0, prewarp="similarity", precision="fp32",
                first_pass_scale=0.5)
    sizes = []
    m.model.backbone.register_forward_hook(lambda module, args, out: sizes.append(tuple(args[0].shape[-2:])))
    res = m.match(a, b)
    err = homography_transfer_error(H, res.keypoints0, res.keypoints1)
    assert len(err) > 200 and np.mean(err < 3) > 0.8
    assert sizes[0] == (128, 160) and all(s == (256, 320) or s == (240, 320) for s in sizes[1:])
    assert len(sizes) == 2  # the small pass, then the warped pair: no full-resolution first pass
    sizes.clear()
    same = m.match(a, a.copy())
    assert len(sizes) == 2 and sizes[1] == (256, 320)  # not warped: the full-resolution single pass
    single = Matcher("light", device="cpu", max_size=0, prewarp="none", precision="fp32").match(a, a.copy())
    assert len(single) > 100
    for k, v in single.arrays().items():
        np.testing.assert_array_equal(v, same.arrays()[k])
    with pytest.raises(UserError, match="first_pass_scale must lie in"):
        Matcher("light", weights=None, device="cpu", first_pass_scale=0.0)


def test_calibration_rule_for_the_threshold_and_the_prewarp(load_script):
    """``choose``: the threshold / passes among the rows without prewarp, then a prewarp mode only if it
    beats "none" by a point without losing homography AUC@10px or more than 2 points of pose AUC@10."""
    choose = load_script("calibrate_inference").choose

    def row(hom5, hom10, pose10):
        return ((hom5 + pose10) / 2, {"auc@5px": hom5, "auc@10px": hom10}, {"auc@10": pose10})

    rows = {
        (0.01, 4, "none"): row(78.0, 85.0, 50.0),  # 64.0
        (0.1, 4, "none"): row(78.0, 85.0, 49.2),  # 63.6: within 0.5 of the best, higher threshold wins
        (0.1, 4, "similarity"): row(90.0, 96.0, 48.0),  # 69.0, pose 1.2 lower: passes
        (0.1, 4, "affine"): row(92.0, 84.0, 50.0),  # 71.0 but loses homography AUC@10px: rejected
        (0.1, 4, "homography"): row(90.6, 96.0, 48.0),  # 69.3: within 0.5 of similarity, simpler wins
        (0.01, 4, "homography"): row(99.0, 99.0, 60.0),  # not at the chosen cell: ignored
    }
    assert choose(rows, prewarp.MODES) == (0.1, 4, "similarity", 69.0, 64.0)
    rows[0.1, 4, "similarity"] = row(90.0, 96.0, 47.0)  # now 2.2 points of pose lost: rejected
    assert choose(rows, prewarp.MODES)[2] == "homography"
    rows[0.1, 4, "homography"] = row(79.0, 96.0, 49.2)  # +0.5 only: not enough
    assert choose(rows, prewarp.MODES)[2:] == ("none", 63.6, 64.0)


def _depth_correspondences(sample: dict, step: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth matches of a rendered pair on a pixel grid (depth + pose, occlusion-checked)."""
    from affineformer.training.supervision import warp_points_depth

    h, w = sample["depth0"].shape[-2:]
    ys, xs = np.mgrid[step // 2 : h : step, step // 2 : w : step]
    pts = torch.tensor(np.stack([xs.ravel(), ys.ravel()], 1), dtype=torch.float32)
    b = torch.zeros(len(pts), dtype=torch.long)

    def f(k):
        return torch.as_tensor(sample[k])[None]

    warped, valid = warp_points_depth(pts, b, f("depth0"), f("depth1"), f("K0"), f("K1"), f("T_0to1"))
    return pts[valid].double().numpy(), warped[valid].double().numpy()


def test_gate_refuses_a_homography_on_a_rendered_scene_with_strong_parallax():
    from affineformer.data.synthetic import render_pair

    k0, k1 = _depth_correspondences(render_pair(0, 0, 320, 240, difficulty=0.8))
    assert len(k0) > 500
    T = prewarp.fit_transform(k0, k1, "homography")
    inliers = prewarp.verified_inliers(k0, k1)
    assert T is not None and inliers.mean() > 0.99  # exact matches: one F explains them all
    residual = np.linalg.norm(apply_homography(T, k0)[0] - k1, axis=1)
    assert np.median(residual) > 2 * prewarp.FIT_THRESHOLD_PX  # strong parallax: no homography fits
    assert prewarp.explained_share(T, k0, k1, inliers) < prewarp.MIN_EXPLAINED


def test_gate_accepts_the_homography_of_a_planar_pair():
    H = np.loadtxt(ASSETS / "sample_H_0to1.txt")
    rng = np.random.default_rng(0)
    k0 = rng.uniform([0, 0], [640, 480], size=(400, 2))
    k1 = apply_homography(H, k0)[0] + rng.normal(0, 0.3, (400, 2))
    k1[:80] = rng.uniform([0, 0], [640, 480], size=(80, 2))  # 20 % outliers
    T = prewarp.fit_transform(k0, k1, "homography")
    inliers = prewarp.verified_inliers(k0, k1)
    assert inliers[80:].mean() > 0.95
    assert prewarp.explained_share(T, k0, k1, inliers) > 0.95


def test_first_pass_rule(load_script):
    """``scripts/validate_first_pass.py``'s verdict: time saved over all pairs (weighted by their number)
    and the per-set accuracy bounds of docs/design.md."""
    mod = load_script("validate_first_pass")

    def rows(real, rendered, hom, times):
        sets = (("real-val", "auc@10", real, 75), ("rendered-777", "auc@10", rendered, 48),
                ("photo-homography-777", "auc@3px", hom, 24))
        return {b: {k: v, "seconds_per_pair": t, "num_pairs": n}
                for (b, k, v, n), t in zip(sets, times, strict=True)}

    full = rows(60.0, 50.0, 87.0, (1.0, 1.0, 2.0))
    assert mod.verdict(full, rows(59.0, 48.0, 86.0, (0.9, 0.9, 1.6)), 0.10)[0]  # bounds met exactly
    # 20 % faster on the 24 homography pairs, 5 % slower on the 123 others: 0.4 % saved overall
    ok, lines = mod.verdict(full, rows(60.0, 50.0, 87.0, (1.05, 1.05, 1.6)), 0.10)
    assert not ok and lines[3].endswith("FAIL") and lines[0].endswith("pass")
    assert not mod.verdict(full, rows(60.0, 47.9, 87.0, (0.5, 0.5, 1.0)), 0.10)[0]  # rendered lost > 2
