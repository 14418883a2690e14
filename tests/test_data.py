"""Known-answer tests of the MegaDepth / ScanNet readers, the homography dataset, augmentation and
``build_dataset``. Fake scenes are written in tmp_path in exactly the on-disk layouts, from views
rendered by the synthetic renderer (so depth, K and poses are exact)."""

from __future__ import annotations

import cv2
import h5py
import numpy as np
import pytest
import torch

from affineformer.data import build_dataset
from affineformer.data.augment import (
    PhotometricConfig,
    jpeg_roundtrip,
    photometric_augment,
    resolve_photometric,
)
from affineformer.data.common import DEPTH_SAMPLE_KEYS, resize_depth, resized_size, scale_intrinsics
from affineformer.data.homography import (
    HomographyDataset,
    homography_overlap,
    sample_homography,
)
from affineformer.data.synthetic import intrinsics, look_at, render_view, sample_scene
from affineformer.data.textures import TextureAtlas, TextureSource
from affineformer.errors import UserError
from affineformer.geometry import apply_homography

DEPTH_KEYS = DEPTH_SAMPLE_KEYS
HOMOGRAPHY_KEYS = {
    "image0",
    "image1",
    "mask0",
    "mask1",
    "H_0to1",
    "scale0",
    "scale1",
    "dataset_name",
    "pair_names",
}


# ----------------------------------------------------------------------------------- helpers
def _views(sizes: list[tuple[int, int]], seed: int = 0) -> list[dict]:
    """Render views of one synthetic scene at the given (W, H) sizes from slightly different poses."""
    rng = np.random.default_rng(seed)
    src = TextureSource(split="train")
    keys = src.draw_keys(rng, 6)
    scene, used = sample_scene(rng, keys)
    atlas = TextureAtlas.build([src.get(keys[k]) for k in used])
    target = np.array([0.0, scene.ground - 0.8, 6.0])
    out = []
    for n, (w, h) in enumerate(sizes):
        K = intrinsics(0.9 * max(w, h), w, h)
        K[0, 2] += 3.0  # off-centre principal point, to see that it is scaled correctly
        T = look_at(np.array([0.4 * n - 0.2, 0.0, 0.2 * n]), target, 0.05 * n)
        v = render_view(scene, atlas, K, T, w, h, supersample=1)
        out.append({"K": K, "T": T, **v})
    return out


def _project(K0, T_0to1, K1, pts, depth):
    X0 = (np.linalg.inv(K0) @ np.c_[pts, np.ones(len(pts))].T) * depth
    X1 = T_0to1[:3, :3] @ X0 + T_0to1[:3, 3:]
    return ((K1 @ X1)[:2] / X1[2]).T, X1[2]


def _depth_consistency(s: dict) -> float:
    """Fraction of view-0 pixels (valid depth, landing inside view 1) whose warped depth agrees
    (5 %) with view 1's depth at the nearest pixel."""
    d0, d1 = s["depth0"].double().numpy(), s["depth1"].double().numpy()
    ys, xs = np.nonzero(d0 > 0)
    pts = np.stack([xs, ys], 1).astype(np.float64)
    q, z = _project(
        s["K0"].double().numpy(), s["T_0to1"].double().numpy(), s["K1"].double().numpy(), pts, d0[ys, xs]
    )
    qi = np.rint(q).astype(int)
    m1 = s["mask1"].numpy()
    ok = (qi[:, 0] >= 0) & (qi[:, 0] < d1.shape[1]) & (qi[:, 1] >= 0) & (qi[:, 1] < d1.shape[0]) & (z > 0)
    ok[ok] &= m1[qi[ok, 1], qi[ok, 0]] & (d1[qi[ok, 1], qi[ok, 0]] > 0)
    assert ok.sum() > 200
    return float(np.mean(np.abs(d1[qi[ok, 1], qi[ok, 0]] - z[ok]) < 0.05 * z[ok]))


# ----------------------------------------------------------------------------------- common
def test_resize_helpers_known_answers():
    assert resized_size(1600, 1200, 840, 8) == (840, 624)  # 1200 * 0.525 = 630 -> 624
    assert resized_size(1200, 1600, 832, 32) == (608, 832)  # 624 -> 608
    assert resized_size(100, 60, None, 32) == (96, 32)
    K = np.array([[100.0, 0, 50.0], [0, 120.0, 40.0], [0, 0, 1]])
    K2 = scale_intrinsics(K, 2.0, 4.0)
    # pixel-centre convention: x' = (x + 0.5) / s - 0.5
    np.testing.assert_allclose(K2, [[50.0, 0, 50.5 / 2 - 0.5], [0, 30.0, 40.5 / 4 - 0.5], [0, 0, 1]])
    d = np.arange(16, dtype=np.float32).reshape(4, 4)
    np.testing.assert_array_equal(resize_depth(d, (2, 2)), [[5, 7], [13, 15]])


# ----------------------------------------------------------------------------------- MegaDepth
@pytest.fixture(scope="module")
def megadepth_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("megadepth")
    views = _views([(192, 144), (144, 192), (160, 120)])
    img_dir = root / "Undistorted_SfM" / "0001" / "images"
    dep_dir = root / "phoenix" / "MegaDepth_v1" / "0001" / "dense0" / "depths"
    img_dir.mkdir(parents=True)
    dep_dir.mkdir(parents=True)
    image_paths, depth_paths = [], []
    for i, v in enumerate(views):
        cv2.imwrite(str(img_dir / f"{i}.png"), np.rint(v["image"] * 255).astype(np.uint8))
        with h5py.File(dep_dir / f"{i}.h5", "w") as f:
            f.create_dataset("depth", data=v["depth"])
        image_paths.append(f"Undistorted_SfM/0001/images/{i}.png")
        depth_paths.append(f"phoenix/MegaDepth_v1/0001/dense0/depths/{i}.h5")
    pair_infos = np.empty(4, dtype=object)
    for k, (pair, ov) in enumerate([((0, 1), 0.4), ((0, 2), 0.05), ((1, 2), 0.9), ((2, 0), 0.65)]):
        pair_infos[k] = (np.array(pair), ov, np.zeros((0, 2)))
    index = root / "scene_info"
    index.mkdir()
    np.savez(
        index / "0001.npz",
        image_paths=np.array(image_paths + [None], dtype=object),
        depth_paths=np.array(depth_paths + [None], dtype=object),
        intrinsics=np.stack([v["K"] for v in views] + [np.eye(3)]),
        poses=np.stack([v["T"] for v in views] + [np.eye(4)]),
        pair_infos=pair_infos,
    )
    return root, views


def test_megadepth_sample_layout_and_overlap_filter(megadepth_root):
    root, views = megadepth_root
    ds = build_dataset(
        "megadepth",
        root=str(root),
        scene_info=str(root / "scene_info"),
        min_overlap=0.1,
        max_overlap=0.7,
        img_resize=96,
        df=8,
    )
    assert len(ds) == 2  # overlaps 0.4 and 0.65 kept, 0.05 and 0.9 dropped
    s = ds[0]
    assert set(s) == DEPTH_KEYS and s["dataset_name"] == "megadepth"
    assert s["pair_names"] == ("Undistorted_SfM/0001/images/0.png", "Undistorted_SfM/0001/images/1.png")
    # 192x144 -> 96x72, 144x192 -> 72x96, both padded to 96x96
    assert s["image0"].shape == (1, 96, 96) and s["depth1"].shape == (96, 96)
    m0, m1 = s["mask0"].numpy(), s["mask1"].numpy()
    assert m0[:72].all() and not m0[72:].any() and m1[:, :72].all() and not m1[:, 72:].any()
    assert float(s["image0"][0, 72:].abs().max()) == 0.0 and float(s["depth0"][72:].abs().max()) == 0.0
    np.testing.assert_allclose(s["scale0"].numpy(), [2.0, 2.0])
    np.testing.assert_allclose(s["K0"].numpy(), scale_intrinsics(views[0]["K"], 2.0, 2.0), rtol=1e-6)
    np.testing.assert_allclose(s["T_0to1"].numpy(), views[1]["T"] @ np.linalg.inv(views[0]["T"]), atol=1e-6)
    np.testing.assert_allclose((s["T_0to1"] @ s["T_1to0"]).numpy(), np.eye(4), atol=1e-5)


def test_megadepth_known_point_projects_consistently(megadepth_root):
    """A world point seen at p_i (original pixels) in view i lies at (p_i + 0.5) / s - 0.5 through
    the dataset's K and relative pose (second pair is (2, 0): 160x120 -> 96x72, s = 5/3)."""
    root, views = megadepth_root
    ds = build_dataset(
        "megadepth",
        root=root,
        scene_info=root / "scene_info" / "0001.npz",
        min_overlap=0.1,
        max_overlap=0.7,
        img_resize=96,
        df=8,
    )
    s = ds[1]
    v0, v1 = views[2], views[0]
    X = np.array([0.3, 0.5, 6.0, 1.0])
    x0c, x1c = v0["T"] @ X, v1["T"] @ X
    p0 = (v0["K"] @ x0c[:3])[:2] / x0c[2]
    p1 = (v1["K"] @ x1c[:3])[:2] / x1c[2]
    sc0, sc1 = s["scale0"].double().numpy(), s["scale1"].double().numpy()
    np.testing.assert_allclose(sc0, [160 / 96, 120 / 72])
    q, _ = _project(
        s["K0"].double().numpy(),
        s["T_0to1"].double().numpy(),
        s["K1"].double().numpy(),
        ((p0 + 0.5) / sc0 - 0.5)[None],
        np.array([x0c[2]]),
    )
    np.testing.assert_allclose(q[0], (p1 + 0.5) / sc1 - 0.5, atol=1e-4)


def test_megadepth_depth_is_consistent_after_resizing(megadepth_root):
    root, _ = megadepth_root
    ds = build_dataset("megadepth", root=root, scene_info=root / "scene_info", img_resize=96, df=8)
    assert len(ds) == 4
    for i in range(len(ds)):
        assert _depth_consistency(ds[i]) > 0.9


def test_megadepth_no_padding_and_errors(megadepth_root, tmp_path):
    root, _ = megadepth_root
    ds = build_dataset(
        "megadepth",
        root=root,
        scene_info=root / "scene_info",
        img_resize=100,
        df=32,
        img_padding=False,
        load_depth=False,
        max_overlap=0.5,
    )
    s = ds[0]
    assert s["image0"].shape == (1, 64, 96) and s["image1"].shape == (1, 96, 64)  # 100x75 -> 96x64
    assert s["mask0"].all() and float(s["depth0"].abs().sum()) == 0.0
    with pytest.raises(UserError):
        build_dataset("megadepth", root=tmp_path / "nope", scene_info=root / "scene_info")
    with pytest.raises(UserError):
        build_dataset("megadepth", root=root, scene_info=tmp_path / "missing.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip file")
    with pytest.raises(UserError):
        build_dataset("megadepth", root=root, scene_info=tmp_path / "bad.npz")
    broken = build_dataset("megadepth", root=tmp_path, scene_info=root / "scene_info")  # images elsewhere
    with pytest.raises(UserError):
        broken[0]


# ----------------------------------------------------------------------------------- ScanNet
@pytest.fixture(scope="module")
def scannet_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("scannet")
    views = _views([(320, 240)] * 3, seed=1)
    scene = root / "scene0007_01"
    for sub in ("color", "depth", "pose", "intrinsic"):
        (scene / sub).mkdir(parents=True)
    frames = [0, 15, 30]
    for f, v in zip(frames, views, strict=True):
        cv2.imwrite(
            str(scene / "color" / f"{f}.jpg"),
            np.rint(v["image"] * 255).astype(np.uint8),
            [cv2.IMWRITE_JPEG_QUALITY, 95],
        )
        cv2.imwrite(str(scene / "depth" / f"{f}.png"), np.rint(v["depth"] * 1000).astype(np.uint16))
        np.savetxt(scene / "pose" / f"{f}.txt", np.linalg.inv(v["T"]))  # camera-to-world
    K4 = np.eye(4)
    K4[:3, :3] = views[0]["K"]
    np.savetxt(scene / "intrinsic" / "intrinsic_depth.txt", K4)
    np.savez(root / "intrinsics.npz", scene0007_01=views[0]["K"])
    np.savez(
        root / "index.npz",
        name=np.array([[7, 1, 0, 15], [7, 1, 0, 30], [7, 1, 15, 30]]),
        score=np.array([0.2, 0.5, 0.9]),
    )
    return root, views


def test_scannet_sample_pose_and_intrinsics(scannet_root):
    root, views = scannet_root
    ds = build_dataset(
        "scannet",
        root=root,
        index=root / "index.npz",
        img_resize=(160, 120),
        intrinsics_size=(320, 240),
        min_score=0.4,
    )
    assert len(ds) == 2  # score 0.2 dropped
    s = ds[0]
    assert set(s) == DEPTH_KEYS and s["dataset_name"] == "scannet"
    assert s["pair_names"] == ("scene0007_01/color/0.jpg", "scene0007_01/color/30.jpg")
    assert s["image0"].shape == (1, 120, 160) and s["mask1"].all() and s["depth0"].shape == (120, 160)
    np.testing.assert_allclose(s["scale0"].numpy(), [2.0, 2.0])
    np.testing.assert_allclose(s["K0"].numpy(), scale_intrinsics(views[0]["K"], 2.0, 2.0), rtol=1e-5)
    # pose files are camera-to-world: the dataset inverts them
    np.testing.assert_allclose(s["T_0to1"].numpy(), views[2]["T"] @ np.linalg.inv(views[0]["T"]), atol=1e-5)
    # depth: millimetres -> metres, nearest-resized (pixel x' <- original 2x' + 1)
    np.testing.assert_allclose(s["depth0"].numpy(), views[0]["depth"][1::2, 1::2], atol=6e-4)
    assert _depth_consistency(s) > 0.9
    # the intrinsics.npz route gives the same K
    ds2 = build_dataset(
        "scannet",
        root=root,
        index=root / "index.npz",
        intrinsics=root / "intrinsics.npz",
        img_resize=(160, 120),
        intrinsics_size=(320, 240),
    )
    assert len(ds2) == 3
    np.testing.assert_allclose(ds2[1]["K1"].numpy(), s["K1"].numpy(), rtol=1e-6)


def test_scannet_errors(scannet_root, tmp_path):
    root, _ = scannet_root
    with pytest.raises(UserError):
        build_dataset("scannet", root=tmp_path / "none", index=root / "index.npz")
    np.savez(tmp_path / "index.npz", name=np.array([[7, 1, 0, 99]]))
    with pytest.raises(UserError):  # frame 99 does not exist
        build_dataset("scannet", root=root, index=tmp_path / "index.npz")[0]
    with pytest.raises(UserError):  # no score to filter on
        build_dataset("scannet", root=root, index=tmp_path / "index.npz", min_score=0.4)
    bad = tmp_path / "bad"
    (bad / "scene0007_01" / "pose").mkdir(parents=True)
    (bad / "scene0007_01" / "pose" / "0.txt").write_text("-inf " * 16)
    from affineformer.data.scannet import read_pose_c2w

    with pytest.raises(UserError):
        read_pose_c2w(bad / "scene0007_01" / "pose" / "0.txt")


# ----------------------------------------------------------------------------------- homography
def _smooth_texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    t = np.zeros((h, w))
    for _ in range(4):
        f = rng.uniform(0.04, 0.12, 2)
        t += np.sin(f[0] * xs + f[1] * ys + rng.uniform(0, 6.3))
    return np.clip(0.5 + 0.12 * t, 0, 1)


@pytest.fixture(scope="module")
def image_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("images")
    rng = np.random.default_rng(0)
    (root / "sub").mkdir()
    for i, (h, w) in enumerate([(360, 480), (400, 400), (300, 520)]):
        path = root / ("sub" if i == 1 else ".") / f"img{i}.png"
        cv2.imwrite(str(path), np.rint(_smooth_texture(rng, h, w) * 65535).astype(np.uint16))
    (root / "notes.txt").write_text("not an image")
    return root


def _warp_error(s: dict, shift: float = 0.0) -> float:
    """Mean |image0(p) - image1(H p)| over p whose image lies well inside image 1 (bilinear)."""
    i0, i1 = s["image0"][0].numpy(), s["image1"][0].numpy()
    h, w = i0.shape
    ys, xs = np.mgrid[0:h, 0:w]
    p = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    q, _ = apply_homography(s["H_0to1"].double().numpy(), p)
    q = q + shift
    ok = (q[:, 0] > 1) & (q[:, 0] < w - 2) & (q[:, 1] > 1) & (q[:, 1] < h - 2)
    v = cv2.remap(i1, q[ok, 0].astype(np.float32)[None], q[ok, 1].astype(np.float32)[None], cv2.INTER_LINEAR)
    assert ok.sum() > 0.2 * h * w
    return float(np.abs(v[0] - i0.ravel()[ok]).mean())


def test_homography_maps_pixel_content(image_folder):
    ds = build_dataset("homography", root=image_folder, size=(160, 120), seed=0, photometric=False, length=6)
    assert len(ds.files) == 3 and len(ds) == 6
    for i in range(len(ds)):
        s = ds[i]
        assert set(s) == HOMOGRAPHY_KEYS and s["dataset_name"] == "homography"
        assert s["image0"].shape == (1, 120, 160) and s["H_0to1"].dtype == torch.float32
        err = _warp_error(s)  # about 1e-3 (interpolation only); a 0.15 px slip gives > 3.5e-3
        assert err < 0.0025
        assert _warp_error(s, 0.5) > 5 * err  # a half-pixel convention slip is detected
        # mask1 is the warped source region: H maps most valid image-0 pixels onto mask1 pixels
        assert s["mask0"].all() and 0.2 < float(s["mask1"].float().mean()) <= 1.0
    a, b = ds[2], ds[2]
    assert torch.equal(a["image1"], b["image1"]) and torch.equal(a["H_0to1"], b["H_0to1"])


def test_homography_photometric_changes_views_not_geometry(image_folder):
    plain = HomographyDataset(image_folder, size=(160, 120), seed=3, photometric=False)
    aug = HomographyDataset(
        image_folder,
        size=(160, 120),
        seed=3,
        photometric=PhotometricConfig(p_brightness=1, p_contrast=1, p_noise=1, p_jpeg=1),
    )
    s, t = plain[0], aug[0]
    assert torch.equal(s["H_0to1"], t["H_0to1"])
    assert float((s["image0"] - t["image0"]).abs().mean()) > 0.01
    assert float((s["image1"] - t["image1"]).abs().mean()) > 0.01


def test_sample_homography_known_answer_and_limits():
    w, h = 64, 48
    zoom = dict(max_angle=0, scale=(2, 2), max_perspective=0, max_translation=0)
    H = sample_homography(np.random.default_rng(0), w, h, min_overlap=0.2, **zoom)
    c = np.array([(w - 1) / 2, (h - 1) / 2])  # a zoom about the centre pixel keeps it fixed
    np.testing.assert_allclose(H, [[2, 0, -c[0]], [0, 2, -c[1]], [0, 0, 1]], atol=1e-12)
    # x2 zoom shows a quarter of view 0: asking for 40 % overlap makes the sampler back off
    H = sample_homography(np.random.default_rng(0), w, h, min_overlap=0.4, **zoom)
    assert homography_overlap(H, w, h) >= 0.4 and H[0, 0] < 2
    rng = np.random.default_rng(1)
    for _ in range(20):
        H = sample_homography(rng, w, h, min_overlap=0.5)
        assert homography_overlap(H, w, h) >= 0.5
        q, wh = apply_homography(H, np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], float))
        assert (wh > 0).all()
    assert np.array_equal(
        sample_homography(np.random.default_rng(5), w, h), sample_homography(np.random.default_rng(5), w, h)
    )


def test_homography_split_and_errors(tmp_path):
    folder = tmp_path / "split"
    folder.mkdir()
    for i in range(20):
        cv2.imwrite(str(folder / f"{i}.jpg"), np.full((50, 60), 10 * i, np.uint8))
    train = HomographyDataset(folder, split="train", holdout=0.5)
    val = HomographyDataset(folder, split="val", holdout=0.5)
    assert train.files and val.files and not set(train.files) & set(val.files)
    assert len(train.files) + len(val.files) == 20
    small = train[0]  # a source smaller than the output size is upsampled, not rejected
    assert small["image0"].shape == (1, 480, 640)
    with pytest.raises(UserError):
        HomographyDataset(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError):
        HomographyDataset(tmp_path / "empty")
    (tmp_path / "corrupt").mkdir()
    (tmp_path / "corrupt" / "x.jpg").write_bytes(b"garbage")
    with pytest.raises(UserError):
        HomographyDataset(tmp_path / "corrupt")[0]


# ----------------------------------------------------------------------------------- augment
def test_photometric_augment():
    img = _smooth_texture(np.random.default_rng(0), 64, 80).astype(np.float32)
    off = PhotometricConfig(
        p_brightness=0, p_contrast=0, p_gamma=0, p_blur=0, p_motion_blur=0, p_noise=0, p_jpeg=0
    )
    assert np.array_equal(photometric_augment(img, np.random.default_rng(0), off), img)
    on = PhotometricConfig(
        p_brightness=1, p_contrast=1, p_gamma=1, p_blur=1, p_motion_blur=1, p_noise=1, p_jpeg=1
    )
    a = photometric_augment(img, np.random.default_rng(1), on)
    b = photometric_augment(img, np.random.default_rng(1), on)
    assert np.array_equal(a, b) and a.shape == img.shape and a.dtype == np.float32
    assert 0 <= a.min() and a.max() <= 1 and np.abs(a - img).mean() > 0.005
    # augmentation keeps geometry: the augmented image still correlates with the original in place
    assert np.corrcoef(a.ravel(), img.ravel())[0, 1] > 0.7
    with pytest.raises(UserError):
        resolve_photometric({"p_sparkle": 1.0})
    assert resolve_photometric({"contrast": [0.9, 1.1]}).contrast == (0.9, 1.1)
    # JPEG at high quality is a small change
    assert np.abs(jpeg_roundtrip(img, 95) - img).max() < 0.03


# ----------------------------------------------------------------------------------- factory
def test_build_dataset_errors(tmp_path):
    with pytest.raises(UserError):
        build_dataset("kitti")
    with pytest.raises(UserError):
        build_dataset("synthetic", sizes=(64, 48))  # misspelt keyword
    with pytest.raises(UserError):
        build_dataset("megadepth")  # required root missing
