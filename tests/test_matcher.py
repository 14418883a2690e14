"""Python API: image loading, the pixel convention through resizing, RANSAC geometry, batching,
determinism and the figures. The model runs with seeded random weights (shapes and paths, not
accuracy, are what is checked here)."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest
import torch

from affineformer.errors import UserError
from affineformer.inference.matcher import Matcher, MatchResult, estimate_geometry
from affineformer.io import LoadedImage, atomic_output, load_image, network_to_original, to_gray_float
from affineformer.viz import plot_affine, plot_matches, select_windows, window_quads


def texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    """Multi-scale random texture, uint8 (h, w)."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for s in (2, 4, 8, 16, 32):
        small = rng.random((max(2, h // s), max(2, w // s))).astype(np.float32)
        img += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


H_TRUE = np.array([[1.02, 0.03, -3.0], [-0.02, 0.99, 2.0], [2e-4, -1e-4, 1.0]])


@pytest.fixture(scope="module")
def pair() -> tuple[np.ndarray, np.ndarray]:
    img0 = texture(96, 128, 0)
    return img0, cv2.warpPerspective(img0, H_TRUE, (128, 96))


@pytest.fixture(scope="module")
def matcher() -> Matcher:
    return Matcher("light", weights=None, device="cpu", threshold=0.0)


# ----------------------------------------------------------------------------------------------
# io


def test_gray_conversion_of_all_input_kinds():
    rgb = np.zeros((10, 12, 3), np.uint8)
    rgb[..., 0] = 255  # pure red
    expected = np.full((10, 12), 0.299, np.float32)
    np.testing.assert_allclose(to_gray_float(rgb), expected, atol=1e-6)
    rgba = np.concatenate([rgb, np.zeros((10, 12, 1), np.uint8)], axis=2)  # alpha is ignored
    np.testing.assert_allclose(to_gray_float(rgba), expected, atol=1e-6)
    np.testing.assert_allclose(to_gray_float(rgb.astype(np.uint16) * 257), expected, atol=1e-6)
    np.testing.assert_allclose(to_gray_float(rgb / 255.0), expected, atol=1e-6)
    chw = torch.from_numpy(rgb / 255.0).permute(2, 0, 1)
    np.testing.assert_allclose(to_gray_float(chw), expected, atol=1e-6)
    np.testing.assert_allclose(to_gray_float(chw[None].half()), expected, atol=1e-3)
    gray16 = np.full((9, 9), 65535, np.uint16)
    np.testing.assert_array_equal(to_gray_float(gray16), np.ones((9, 9), np.float32))


def test_file_colour_order_and_16_bit(tmp_path):
    bgr = np.zeros((16, 16, 3), np.uint8)
    bgr[..., 2] = 255  # red in OpenCV's BGR order
    cv2.imwrite(str(tmp_path / "red.png"), bgr)
    np.testing.assert_allclose(load_image(tmp_path / "red.png").image, 0.299, atol=1e-6)
    cv2.imwrite(str(tmp_path / "g16.png"), np.full((16, 20), 32768, np.uint16))
    loaded = load_image(str(tmp_path / "g16.png"))
    assert loaded.original_size == (20, 16)
    np.testing.assert_allclose(loaded.image, 32768 / 65535, atol=1e-6)


def test_bad_files_raise_user_error(tmp_path):
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "notes.txt").write_text("hello")
    for path, message in [
        (tmp_path / "missing.png", "not found"),
        (tmp_path, "folder"),
        (tmp_path / "empty.png", "empty"),
        (tmp_path / "notes.txt", "not a readable image"),
    ]:
        with pytest.raises(UserError, match=message):
            load_image(path)


def test_corrupt_jpeg_and_tiny_images(tmp_path):
    ok, buf = cv2.imencode(".jpg", texture(64, 64))
    (tmp_path / "cut.jpg").write_bytes(buf.tobytes()[: len(buf) // 2])
    with pytest.raises(UserError, match="not a readable image"):
        load_image(tmp_path / "cut.jpg")
    with pytest.raises(UserError, match="smaller than the minimum 8"):
        load_image(np.zeros((7, 100), np.uint8))
    with pytest.raises(UserError, match="gives 100x7"):  # fine before resizing, too small after
        load_image(np.zeros((16, 228), np.uint8), max_size=100)
    for bad, msg in [
        (np.full((9, 9), 255.0), r"\[0, 1\]"),
        (np.full((9, 9), np.nan), "NaN"),
        (np.zeros((9, 9, 2), np.uint8), "channels"),
        (np.zeros((9, 9), np.int32), "pixel type"),
        ([[0, 1]], "expected a file path"),
    ]:
        with pytest.raises(UserError, match=msg):
            load_image(bad)


def test_resize_keeps_pixel_centre_convention():
    img = np.zeros((300, 400), np.uint8)
    img[60:62, 100:102] = 255  # a 2x2 dot centred at original pixel (100.5, 60.5)
    loaded = load_image(img, max_size=200)
    assert loaded.image.shape == (150, 200) and loaded.scale == (2.0, 2.0)
    ys, xs = np.nonzero(loaded.image > 0.5)
    centre_net = np.array([xs.mean(), ys.mean()])  # (50, 30) in network pixels
    np.testing.assert_allclose(loaded.to_original(centre_net), [100.5, 60.5], atol=1e-6)
    np.testing.assert_allclose(loaded.to_network(loaded.to_original(centre_net)), centre_net, atol=1e-5)
    np.testing.assert_allclose(network_to_original(np.zeros(2), (2.0, 3.0)), [0.5, 1.0])


def test_atomic_output_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.npz"
    with pytest.raises(RuntimeError), atomic_output(target) as tmp:
        tmp.write_bytes(b"partial")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(UserError, match="does not exist"), atomic_output(tmp_path / "no" / "x.npz"):
        pass


# ----------------------------------------------------------------------------------------------
# RANSAC geometry


def test_homography_recovered_with_outliers():
    rng = np.random.default_rng(1)
    p0 = rng.uniform(0, 500, (200, 2))
    q = np.c_[p0, np.ones(200)] @ H_TRUE.T
    p1 = q[:, :2] / q[:, 2:]
    outlier = np.zeros(200, bool)
    outlier[::5] = True
    p1[outlier] += rng.uniform(30, 80, (outlier.sum(), 2))
    Hm, inliers, R, t = estimate_geometry(p0, p1, "homography", ransac_threshold=1.0)
    np.testing.assert_allclose(Hm / Hm[2, 2], H_TRUE, atol=1e-6)
    np.testing.assert_array_equal(inliers, ~outlier)
    assert R is None and t is None
    Hm, inliers, _, _ = estimate_geometry(p0[:3], p1[:3], "homography")
    assert Hm is None and inliers.tolist() == [False] * 3


def _two_views(n: int = 150, seed: int = 2):
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-2, 2, (n, 2)), rng.uniform(4, 8, n)]
    K0 = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    K1 = np.array([[450.0, 0, 300], [0, 450, 250], [0, 0, 1]])
    a = 0.2
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    t = np.array([-1.0, 0.1, 0.2])
    x0 = (K0 @ X.T).T
    x1 = (K1 @ (R @ X.T + t[:, None])).T
    return x0[:, :2] / x0[:, 2:], x1[:, :2] / x1[:, 2:], K0, K1, R, t / np.linalg.norm(t)


def test_fundamental_and_essential_with_outliers():
    p0, p1, K0, K1, R_true, t_true = _two_views()
    p1 = p1.copy()
    p1[:20] += 40.0  # gross outliers
    F, inl, _, _ = estimate_geometry(p0, p1, "fundamental", ransac_threshold=0.5)
    assert inl[20:].mean() > 0.97 and not inl[:20].any()
    x0, x1 = np.c_[p0, np.ones(len(p0))], np.c_[p1, np.ones(len(p1))]
    F = F / np.linalg.norm(F)
    assert np.abs(np.einsum("ni,ij,nj->n", x1[20:], F, x0[20:])).max() < 1e-3
    E, inl, R, t = estimate_geometry(p0, p1, "essential", K0=K0, K1=K1, ransac_threshold=0.5)
    assert E.shape == (3, 3) and not inl[:20].any() and inl[20:].mean() > 0.97
    angle = np.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1)))
    assert angle < 0.5 and float(t @ t_true) > 0.999
    with pytest.raises(UserError, match="K0"):
        estimate_geometry(p0, p1, "essential")
    with pytest.raises(UserError, match="unknown geometry"):
        estimate_geometry(p0, p1, "affine")


# ----------------------------------------------------------------------------------------------
# Matcher (real model, seeded random weights)


def test_match_outputs_and_determinism(matcher, pair):
    r1 = matcher.match(*pair, geometry="homography")
    assert isinstance(r1, MatchResult) and len(r1) > 0
    assert r1.keypoints0.shape == r1.keypoints1.shape == (len(r1), 2) and r1.confidence.shape == (len(r1),)
    assert r1.keypoints0.dtype == np.float32 and r1.inliers.dtype == bool and r1.matrix.shape == (3, 3)
    assert (r1.confidence > 0).all() and (r1.confidence <= 1).all()
    # keypoints0 are coarse-cell centres 8c + 3.5 at full resolution
    np.testing.assert_allclose((r1.keypoints0 - 3.5) % 8, 0, atol=1e-4)
    for kp, (w, h) in ((r1.keypoints0, r1.image_size0), (r1.keypoints1, r1.image_size1)):
        assert (kp >= 0).all() and (kp[:, 0] <= w - 1).all() and (kp[:, 1] <= h - 1).all()
    r2 = matcher.match(*pair, geometry="homography")
    for k, v in r1.arrays().items():
        np.testing.assert_array_equal(v, r2.arrays()[k])
    # another Matcher with random weights is the same network (seeded initialisation)
    other = Matcher("light", weights=None, device="cpu", threshold=0.0)
    np.testing.assert_array_equal(other.match(*pair).keypoints1, r1.keypoints1)


def test_inputs_as_path_array_tensor_agree(matcher, pair, tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), pair[0])
    cv2.imwrite(str(tmp_path / "b.png"), pair[1])
    from_path = matcher.match(tmp_path / "a.png", str(tmp_path / "b.png"))
    from_tensor = matcher.match(torch.from_numpy(pair[0]) / 255.0, pair[1])
    np.testing.assert_array_equal(from_path.keypoints1, from_tensor.keypoints1)
    np.testing.assert_array_equal(from_path.confidence, from_tensor.confidence)
    loaded = matcher.load(pair[0], "zero")  # a pre-loaded image is used as is
    assert isinstance(loaded, LoadedImage) and loaded.name == "zero"
    np.testing.assert_array_equal(matcher.match(loaded, pair[1]).keypoints1, from_path.keypoints1)


def test_max_size_maps_back_to_original_pixels(pair):
    big0 = cv2.resize(pair[0], (256, 192), interpolation=cv2.INTER_CUBIC)
    big1 = cv2.resize(pair[1], (256, 192), interpolation=cv2.INTER_CUBIC)
    m = Matcher("light", weights=None, device="cpu", threshold=0.0, max_size=128)
    r = m.match(big0, big1)
    assert r.scale0 == (2.0, 2.0) and r.network_size0 == (128, 96) and r.image_size0 == (256, 192)
    assert len(r) > 0
    # network cell centres 8c + 3.5 become (8c + 4) * 2 - 0.5 = 16c + 7.5 in original pixels
    np.testing.assert_allclose((r.keypoints0 - 7.5) % 16, 0, atol=1e-4)


def test_default_max_size_notice(caplog):
    matcher = Matcher("light", weights=None, device="cpu")
    with caplog.at_level(logging.WARNING, logger="affineformer.inference.matcher"):
        loaded = matcher.load(np.zeros((16, 3200), np.uint8))
    assert loaded.size == (1600, 8) and loaded.scale == (2.0, 2.0)
    assert len(caplog.records) == 1 and "1600" in caplog.records[0].getMessage()
    with caplog.at_level(logging.WARNING, logger="affineformer.inference.matcher"):
        matcher.load(np.zeros((16, 1600), np.uint8))  # below the limit
        assert matcher.load(np.zeros((3000, 20), np.uint8)).size == (11, 1600)  # noticed once only
    assert len(caplog.records) == 1


def test_threshold_keeps_a_subset(matcher, pair):
    low = matcher.match(*pair)
    cut = float(np.median(low.confidence))
    high = Matcher("light", weights=None, device="cpu", threshold=cut).match(*pair)
    assert 0 < len(high) < len(low) and (high.confidence > cut).all()
    pairs_low = {tuple(k) for k in np.c_[low.keypoints0, low.keypoints1].tolist()}
    assert all(tuple(k) in pairs_low for k in np.c_[high.keypoints0, high.keypoints1].tolist())


def test_match_batch_equals_single_matches(matcher, pair):
    small = (pair[0][:80, :112], pair[1][:80, :112])  # pads to 96x128 like the full pair: same batch
    other = (pair[0][:64, :64], pair[1][:64, :64])  # a different padded size: its own batch
    pairs = [pair, other, small]
    batched = matcher.match_batch(pairs, batch_size=2)  # pair and small share one forward pass
    assert len(batched) == 3
    for (a, b), res in zip(pairs, batched, strict=True):
        single = matcher.match(a, b)
        assert len(res) == len(single)
        np.testing.assert_allclose(res.keypoints0, single.keypoints0)
        np.testing.assert_allclose(res.keypoints1, single.keypoints1, atol=1e-3)
        np.testing.assert_allclose(res.confidence, single.confidence, rtol=1e-4)
        w, h = res.image_size0
        assert (res.keypoints0[:, 0] <= w - 1).all() and (res.keypoints0[:, 1] <= h - 1).all()
        w1, h1 = res.image_size1
        assert (
            (res.keypoints1 >= 0).all()
            and (res.keypoints1[:, 0] <= w1 - 1).all()
            and (res.keypoints1[:, 1] <= h1 - 1).all()
        )


def test_feature_cache_runs_each_images_backbone_once(pair):
    """Three pairs over three images: with the cache each image goes through the backbone once (3
    image passes instead of 6) and every pair's matches are those of the uncached matcher (fp32)."""
    a, b = pair
    c = cv2.warpAffine(a, np.float32([[1, 0, 3.0], [0, 1, -2.0]]), (128, 96))
    plain = Matcher("light", weights=None, device="cpu", threshold=0.0, precision="fp32")
    cached = Matcher("light", weights=None, device="cpu", threshold=0.0, precision="fp32", feature_cache=4)
    passes = []
    cached.model.backbone.register_forward_hook(lambda module, args, out: passes.append(args[0].shape[0]))
    arrays = {"a": a, "b": b, "c": c}
    images = {k: cached.load(v, k) for k, v in arrays.items()}
    for x, y in (("a", "b"), ("a", "c"), ("b", "c")):
        got = cached.match(images[x], images[y])
        want = plain.match(plain.load(arrays[x], x), plain.load(arrays[y], y))
        assert len(got) == len(want) > 0
        np.testing.assert_array_equal(got.keypoints0, want.keypoints0)
        np.testing.assert_array_equal(got.keypoints1, want.keypoints1)
    assert sum(passes) == 3
    with pytest.raises(UserError, match="feature_cache"):
        Matcher(weights=None, feature_cache=-1)


def test_bad_matcher_options():
    with pytest.raises(UserError, match="threshold"):
        Matcher(weights=None, threshold=1.5)
    with pytest.raises(UserError, match="max_size"):
        Matcher(weights=None, max_size=4)
    with pytest.raises(UserError, match="device"):
        Matcher(weights=None, device="tpu")


# ----------------------------------------------------------------------------------------------
# Figures


def test_window_quads_known_affines():
    ident = np.zeros((2, 3, 2, 3))
    ident[..., 0, 0] = ident[..., 1, 1] = 1.0
    src, dst = window_quads(ident)
    np.testing.assert_allclose(dst, src)
    np.testing.assert_allclose(src[1, 2], [[7.5, 3.5], [11.5, 3.5], [11.5, 7.5], [7.5, 7.5]])
    shifted = ident.copy()
    shifted[..., 0, 2], shifted[..., 1, 2] = 2.0, -1.0
    shifted[..., 0, 0] = 2.0  # x doubled
    _, dst = window_quads(shifted)
    np.testing.assert_allclose(dst[0, 0], [[1.0, -1.5], [9.0, -1.5], [9.0, 2.5], [1.0, 2.5]])


def test_plots_are_written(matcher, pair, tmp_path):
    res = matcher.match(*pair, geometry="homography", return_intermediates=True)
    assert res.intermediates and res.intermediates[-1]["affine0"].shape == (3, 4, 2, 3)
    assert res.intermediates[-1]["fusion0"].shape == (12, 16)
    assert len(select_windows(res, 100)) == 3 * 4  # 96x128: all 3 x 4 windows of 32x32 px are inside
    cropped = matcher.match(pair[0][:80, :112], pair[1], return_intermediates=True)
    assert len(select_windows(cropped, 100)) == 2 * 3  # 80x112 pads to 96x128; only 2 x 3 windows inside
    assert len(select_windows(cropped, 4)) == 4
    plot_matches(*pair, res, tmp_path / "m.png", dpi=60)
    plot_affine(*pair, res, tmp_path / "a.png", num_windows=5, dpi=60)
    for name in ("m.png", "a.png"):
        img = cv2.imread(str(tmp_path / name))
        assert img is not None and img.shape[0] > 100 and img.shape[1] > 250
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "m.png"]
    with pytest.raises(UserError, match="cannot save a figure"):
        plot_matches(*pair, res, tmp_path / "m.xyz")
    with pytest.raises(UserError, match="return_intermediates"):
        plot_affine(*pair, matcher.match(*pair), tmp_path / "b.png")


def test_select_windows_spreads_over_the_image():
    rows, cols = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
    log_sigma = np.stack([rows + cols, np.zeros((4, 4))], axis=-1).astype(np.float32)  # best at top left
    affine = np.zeros((4, 4, 2, 3), np.float32)
    res = MatchResult(
        keypoints0=np.zeros((0, 2), np.float32),
        keypoints1=np.zeros((0, 2), np.float32),
        confidence=np.zeros(0, np.float32),
        image_size0=(128, 128),
        image_size1=(128, 128),
        network_size0=(128, 128),
        network_size1=(128, 128),
        intermediates=[{"affine0": affine, "log_sigma0": log_sigma}],
    )
    # one window per quadrant, most certain first (ties in raster order)
    np.testing.assert_array_equal(select_windows(res, 4), [[0, 0], [0, 2], [2, 0], [2, 2]])
    assert select_windows(res, 16)[0].tolist() == [0, 0] and len(select_windows(res, 50)) == 16


def test_calibration_maps_the_confidence_and_min_confidence_keeps_the_surer_matches(pair):
    from affineformer.inference.calibration import apply

    raw = Matcher("light", weights=None, device="cpu", threshold=0.0).match(*pair)
    assert len(raw) > 20
    lo, hi = float(raw.confidence.min()), float(raw.confidence.max())
    knots = [[lo, hi], [0.1, 0.9]]  # a known monotone map of this pair's score range
    calibrated = Matcher("light", weights=None, device="cpu", threshold=0.0)
    calibrated.calibration = knots
    res = calibrated.match(*pair)
    np.testing.assert_array_equal(res.keypoints0, raw.keypoints0)
    np.testing.assert_allclose(res.confidence, apply(knots, raw.confidence), rtol=1e-6)
    surer = Matcher("light", weights=None, device="cpu", threshold=0.0, min_confidence=0.5)
    surer.calibration = knots
    kept = surer.match(*pair)
    expected = apply(knots, raw.confidence) >= 0.5
    assert 0 < len(kept) == int(expected.sum()) < len(raw)
    np.testing.assert_array_equal(kept.keypoints0, raw.keypoints0[expected])
    with pytest.raises(UserError, match="min_confidence"):
        Matcher("light", weights=None, device="cpu", min_confidence=1.5)


def test_min_confidence_default_comes_from_the_weights_file(pair, tmp_path):
    """A weights file may carry a validated confidence floor (inference field ``min_confidence``): the
    matcher applies it unless told otherwise. The shipped file carries 0.8 (docs/design.md "Real
    footage in training", round 15); a copy with another floor shows the file's value is what applies."""
    import shutil

    from affineformer.weights import default_weights_path, read_inference_defaults, set_inference_defaults

    shipped = default_weights_path("light")
    assert read_inference_defaults(shipped)["min_confidence"] == 0.8
    common = {"variant": "light", "device": "cpu", "threshold": 0.0, "min_verified": 0, "prewarp": "none"}
    assert Matcher(weights="default", **common).min_confidence == 0.8
    raw = Matcher(weights="default", min_confidence=0.0, **common).match(*pair)  # the caller's wins
    # a floor inside this pair's range (its top knot saturates, so not the median): it has work to do
    floor = round(0.5 * float(raw.confidence.min() + raw.confidence.max()), 3)
    assert floor != 0.8
    path = tmp_path / "floored.safetensors"
    shutil.copy(shipped, path)
    set_inference_defaults(path, {**read_inference_defaults(shipped), "min_confidence": floor})
    floored = Matcher(weights=str(path), **common)
    assert floored.min_confidence == floor
    assert Matcher(weights=str(path), min_confidence=0.0, **common).min_confidence == 0.0
    kept = floored.match(*pair)
    expected = raw.confidence >= floor
    assert 0 < int(expected.sum()) < len(raw)
    np.testing.assert_array_equal(kept.keypoints0, raw.keypoints0[expected])


def test_min_verified_returns_nothing_for_a_pair_with_too_few_epipolar_inliers(pair):
    from affineformer.inference.prewarp import verified_inliers

    raw = Matcher("light", weights=None, device="cpu", threshold=0.0, min_verified=0).match(*pair)
    n = int(verified_inliers(raw.keypoints0.astype(np.float64), raw.keypoints1.astype(np.float64)).sum())
    assert n >= 8  # the fundamental matrix was fitted: the check has something to count
    kept = Matcher("light", weights=None, device="cpu", threshold=0.0, min_verified=n).match(*pair)
    np.testing.assert_array_equal(kept.keypoints0, raw.keypoints0)
    refused = Matcher("light", weights=None, device="cpu", threshold=0.0, min_verified=n + 1).match(*pair)
    assert len(refused) == 0 and refused.keypoints0.shape == (0, 2)
    with pytest.raises(UserError, match="min_verified"):
        Matcher("light", weights=None, device="cpu", min_verified=-1)


def test_the_calibration_script_fits_every_raw_score_under_a_files_floor(pair, load_script):
    """scripts/calibrate_confidence.py fits its map on the raw scores of every match: the shipped file's
    floor (0.8, a threshold on the *calibrated* confidence) and its map are off while it collects them,
    so the fit sees the scores the floor would cut (docs/weights.md "Stage 17": before the fix it saw
    only raw scores of at least 0.8)."""
    script = load_script("calibrate_confidence")
    common = {"variant": "light", "weights": "default", "device": "cpu", "threshold": 0.0,
              "min_verified": 0, "prewarp": "none"}
    shipped = Matcher(**common)
    assert shipped.min_confidence == 0.8 and shipped.calibration is not None
    unmapped_only = Matcher(**common)  # what the script did before: the map off, the floor left on
    unmapped_only.calibration = None
    cut = unmapped_only.match(*pair)
    script.raw_scores(shipped)
    raw = shipped.match(*pair)
    reference = Matcher(**common, min_confidence=0.0)
    reference.calibration = None
    expected = reference.match(*pair)
    np.testing.assert_array_equal(raw.keypoints0, expected.keypoints0)
    np.testing.assert_array_equal(raw.confidence, expected.confidence)
    assert float(raw.confidence.min()) < 0.8 and len(cut) == int((raw.confidence >= 0.8).sum()) < len(raw)
