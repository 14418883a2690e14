"""Known-answer tests of the synthetic 3D scene renderer and its textures."""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest
import torch

from affineformer.data import build_dataset
from affineformer.data.common import DEPTH_SAMPLE_KEYS, split_fraction
from affineformer.data.synthetic import (
    Box,
    Scene,
    cast_pixels,
    intrinsics,
    look_at,
    render_pair,
    render_view,
)
from affineformer.data.textures import TextureAtlas, TextureSource, procedural_texture
from affineformer.errors import UserError

DEPTH_KEYS = DEPTH_SAMPLE_KEYS


def _grid(h: int, w: int, step: int = 1) -> np.ndarray:
    ys, xs = np.mgrid[0:h:step, 0:w:step]
    return np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)


def _project(sample: dict, pts: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Back-project view-0 pixels with depth, move by T_0to1, project with K1 -> pixels, z1."""
    K0, K1 = sample["K0"].double().numpy(), sample["K1"].double().numpy()
    T = sample["T_0to1"].double().numpy()
    X0 = (np.linalg.inv(K0) @ np.c_[pts, np.ones(len(pts))].T) * depth
    X1 = T[:3, :3] @ X0 + T[:3, 3:]
    return ((K1 @ X1)[:2] / X1[2]).T, X1[2]


@pytest.fixture(scope="module")
def pair() -> dict:
    return render_pair(3, 0, width=320, height=240, difficulty=0.8, debug=True)


def test_sample_dict_follows_conventions(pair):
    assert DEPTH_KEYS <= set(pair)
    s = render_pair(3, 0, width=96, height=64)
    assert set(s) == DEPTH_KEYS
    assert s["image0"].shape == (1, 64, 96) and s["image0"].dtype == torch.float32
    assert s["mask0"].dtype == torch.bool and s["mask0"].shape == (64, 96)
    assert s["depth1"].shape == (64, 96) and s["K1"].shape == (3, 3) and s["T_1to0"].shape == (4, 4)
    assert 0.0 <= float(s["image0"].min()) and float(s["image0"].max()) <= 1.0
    assert torch.allclose(s["T_0to1"] @ s["T_1to0"], torch.eye(4), atol=1e-5)
    assert s["dataset_name"] == "synthetic" and len(s["pair_names"]) == 2


def check_depth_and_pose(pair: dict, depth_abs: float, depth_rel: float, uv_rel: float):
    """Exact ray casts against ``pair``'s depth and pose (a ``render_pair(..., debug=True)`` sample):
    every second pixel of view 0 has its stored depth (closer than ``depth_abs + depth_rel * depth``;
    0 where nothing is hit), and,
    moved by depth, K and pose into view 1, lands on the same surface point there (surface id, and
    surface coordinates within ``1e-3 + uv_rel * depth`` metres) unless something nearer hides it.
    Returns the view-0 casts, the visible and occluded masks (over the points inside view 1) and the
    view-1 casts, for further checks."""
    scene, d0 = pair["scene"], pair["depth0"].double().numpy()
    h, w = d0.shape
    pts = _grid(h, w, 2)
    c0 = cast_pixels(scene, pair["K0"].double().numpy(), pair["T0"], pts)
    stored = d0[pts[:, 1].astype(int), pts[:, 0].astype(int)]
    hit = c0["depth"] > 0
    assert (stored[~hit] == 0).all()  # nothing hit: no depth
    assert (np.abs(c0["depth"] - stored)[hit] < depth_abs + depth_rel * c0["depth"][hit]).all()
    q, z1 = _project(pair, pts, c0["depth"])
    inside = (c0["depth"] > 0) & (z1 > 0) & (q[:, 0] > -0.5) & (q[:, 0] < w - 0.5) & (q[:, 1] > -0.5)
    inside &= q[:, 1] < h - 0.5
    c1 = cast_pixels(scene, pair["K1"].double().numpy(), pair["T1"], q[inside])
    z = z1[inside]
    visible = np.abs(c1["depth"] - z) < 1e-4 * z
    occluded = c1["depth"] < z * (1 - 1e-4)
    assert (visible | occluded).all()  # never "behind" the surface: depth is exact
    s0, uv0 = c0["surface"][inside], c0["uv"][inside]
    assert (c1["surface"][visible] == s0[visible]).all()
    err = np.abs(c1["uv"][visible] - uv0[visible]).max(axis=1)
    assert (err < 1e-3 + uv_rel * z[visible]).all()  # metres on the surface
    return c0, visible, occluded, c1, s0


def test_depth_and_pose_are_exact(pair):
    """A view-0 pixel moved by depth, K and pose lands on the same surface point in view 1, unless
    something nearer hides it there (occlusion)."""
    _, visible, occluded, c1, s0 = check_depth_and_pose(pair, depth_abs=1e-5, depth_rel=0.0, uv_rel=0.0)
    assert visible.sum() > 5000 and occluded.sum() > 50
    assert (c1["surface"][occluded] != s0[occluded]).all()


def test_depth_maps_detect_occlusion(pair):
    """With only the sample dict (as supervision sees it): nearest-pixel depth of view 1 agrees
    with the warped depth for visible points and is clearly smaller for occluded ones."""
    d0, d1 = pair["depth0"].double().numpy(), pair["depth1"].double().numpy()
    h, w = d0.shape
    pts = _grid(h, w, 2)
    depth = d0[pts[:, 1].astype(int), pts[:, 0].astype(int)]
    q, z1 = _project(pair, pts, depth)
    qi = np.rint(q).astype(int)
    ok = (depth > 0) & (z1 > 0) & (qi[:, 0] >= 0) & (qi[:, 0] < w) & (qi[:, 1] >= 0) & (qi[:, 1] < h)
    truth = cast_pixels(pair["scene"], pair["K1"].double().numpy(), pair["T1"], q[ok])
    visible = np.abs(truth["depth"] - z1[ok]) < 1e-4 * z1[ok]
    rel = (z1[ok] - d1[qi[ok, 1], qi[ok, 0]]) / z1[ok]
    assert np.mean(np.abs(rel[visible]) < 0.05) > 0.97
    assert np.mean(rel[~visible] > 0.05) > 0.85


def test_rendered_intensity_is_view_consistent(pair):
    """Corresponding visible points have nearly the same intensity; shuffled ones do not."""
    i0, i1 = pair["image0"][0].numpy(), pair["image1"][0].numpy()
    s0 = pair["surface0"]
    h, w = i0.shape
    pts = _grid(h, w, 3)
    c0 = cast_pixels(pair["scene"], pair["K0"].double().numpy(), pair["T0"], pts)
    q, z1 = _project(pair, pts, c0["depth"])
    ok = (c0["depth"] > 0) & (q[:, 0] > 2) & (q[:, 0] < w - 3) & (q[:, 1] > 2) & (q[:, 1] < h - 3)
    c1 = cast_pixels(pair["scene"], pair["K1"].double().numpy(), pair["T1"], q[ok])
    vis = np.abs(c1["depth"] - z1[ok]) < 1e-4 * z1[ok]
    p, qq = pts[ok][vis], q[ok][vis]
    # stay off geometric edges in view 0, where pixels mix surfaces
    r, c = p[:, 1].astype(int), p[:, 0].astype(int)
    flat = np.ones(len(p), bool)
    for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):
        flat &= s0[np.clip(r + dy, 0, h - 1), np.clip(c + dx, 0, w - 1)] == s0[r, c]
    a = i0[r[flat], c[flat]]
    b = cv2.remap(
        i1, qq[flat, 0].astype(np.float32)[None], qq[flat, 1].astype(np.float32)[None], cv2.INTER_LINEAR
    )[0]
    corr = np.corrcoef(a, b)[0, 1]
    shuffled = np.corrcoef(a, np.random.default_rng(0).permutation(b))[0, 1]
    assert corr > 0.8 and abs(shuffled) < 0.1
    assert np.median(np.abs(a - b)) < 0.05


def _flat_atlas() -> TextureAtlas:
    return TextureAtlas.build([np.full((8, 8), 0.5, np.float32)])


def test_known_depth_of_wall_and_ground():
    """Camera at the origin looking down +z: a wall z = 5 has depth 5; the ground y = 1.5 has
    depth 1.5 * fy / (v - cy) below the horizon; above the wall... nothing else exists."""
    w, h = 64, 48
    K = intrinsics(50.0, w, h)
    T = np.eye(4)
    scene = Scene(
        np.array([2, 1]),
        np.array([5.0, 1.5]),
        (),
        np.zeros(2, np.int64),
        np.ones(2),
        np.zeros((2, 2)),
        np.ones(2),
    )
    view = render_view(scene, _flat_atlas(), K, T, w, h, supersample=2)
    v = np.arange(h, dtype=np.float64)[:, None] - K[1, 2]
    ground = np.where(v > 0, 1.5 * K[1, 1] / np.where(v > 0, v, 1.0), np.inf)
    expected = np.minimum(ground, 5.0) * np.ones((1, w))
    np.testing.assert_allclose(view["depth"], expected, rtol=1e-5)
    assert (view["surface"][expected < 5.0] == 1).all() and (view["surface"][expected == 5.0] == 0).all()
    # uv of the wall are (x, y) in metres: pixel (u, v) -> ((u - cx) * 5 / f, (v - cy) * 5 / f)
    np.testing.assert_allclose(view["uv"][0, 0], [(0 - K[0, 2]) * 5 / 50, (0 - K[1, 2]) * 5 / 50], rtol=1e-5)


def test_box_face_and_occlusion_known_answer():
    """A box 3 m ahead (half size 0.5, no yaw) in front of a wall at 8 m: the central ray hits its
    -z face (id 1 + 2*2 + 0) at depth 2.5; a ray past its side sees the wall at depth 8."""
    w, h = 32, 32
    K = intrinsics(40.0, w, h)
    box = Box(np.array([0.0, 0.0, 3.0]), np.array([0.5, 0.5, 0.5]), 0.0)
    scene = Scene(
        np.array([2]),
        np.array([8.0]),
        (box,),
        np.zeros(7, np.int64),
        np.ones(7),
        np.zeros((7, 2)),
        np.ones(7),
    )
    c = cast_pixels(scene, K, np.eye(4), np.array([[K[0, 2], K[1, 2]], [K[0, 2] + 15.0, K[1, 2]]]))
    np.testing.assert_allclose(c["depth"], [2.5, 8.0], rtol=1e-9)
    assert c["surface"].tolist() == [1 + 4, 0]
    # seen from the side (camera at x = 3 looking at the box centre), the +x face (id 1 + 0 + 1) at depth 2.5
    T = look_at(np.array([3.0, 0.0, 3.0]), np.array([0.0, 0.0, 3.0]))
    c = cast_pixels(scene, K, T, np.array([[K[0, 2], K[1, 2]]]))
    np.testing.assert_allclose(c["depth"], [2.5], rtol=1e-9)
    assert c["surface"].tolist() == [2]


def test_rendering_is_deterministic():
    a = render_pair(11, 4, width=80, height=64)
    b = render_pair(11, 4, width=80, height=64)
    c = render_pair(11, 5, width=80, height=64)
    for k in ("image0", "image1", "depth0", "K1", "T_0to1"):
        assert torch.equal(a[k], b[k])
    assert not torch.equal(a["image0"], c["image0"])


def test_difficulty_grades_the_viewpoint_change():
    def angle(s):
        R = s["T_0to1"][:3, :3].double().numpy()
        return math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1)))

    easy = [angle(render_pair(1, i, width=48, height=32, difficulty=0.0)) for i in range(6)]
    hard = [angle(render_pair(1, i, width=48, height=32, difficulty=1.0)) for i in range(6)]
    assert np.mean(easy) < 10.0 and np.mean(hard) > 25.0
    with pytest.raises(UserError):
        render_pair(1, 0, width=48, height=32, difficulty=1.5)


def test_atlas_lookup_known_answers():
    rng = np.random.default_rng(0)
    tex = rng.random((16, 16)).astype(np.float32)
    atlas = TextureAtlas.build([np.zeros((8, 8), np.float32), tex])
    ys, xs = np.mgrid[0:16, 0:16]
    t1 = np.ones(256, np.int64)
    np.testing.assert_allclose(
        atlas.sample(t1, xs.ravel() * 1.0, ys.ravel() * 1.0, np.zeros(256)), tex.ravel(), atol=1e-6
    )
    # wrap-around: shifting by the side gives the same value; half-way is the bilinear mean
    np.testing.assert_allclose(
        atlas.sample(t1[:1], np.array([16.0 + 3]), np.array([-16.0 + 5]), np.zeros(1)), [tex[5, 3]], atol=1e-6
    )
    np.testing.assert_allclose(
        atlas.sample(t1[:1], np.array([15.5]), np.array([2.0]), np.zeros(1)),
        [(tex[2, 15] + tex[2, 0]) / 2],
        atol=1e-6,
    )
    # level 1 texel (i, j) is the 2x2 mean, centred at level-0 texel 2i + 0.5
    lvl1 = tex.reshape(8, 2, 8, 2).mean(axis=(1, 3))
    np.testing.assert_allclose(
        atlas.sample(t1[:1], np.array([2 * 3 + 0.5]), np.array([2 * 1 + 0.5]), np.ones(1)),
        [lvl1[1, 3]],
        atol=1e-6,
    )


def _wrap_is_typical(t: np.ndarray) -> bool:
    """The column pair across the wrap (last, first) differs no more than the worst inner pair."""
    inner = np.abs(np.diff(t, axis=1)).mean(axis=0)
    return float(np.abs(t[:, 0] - t[:, -1]).mean()) <= 1.1 * float(inner.max()) + 1e-3


def test_procedural_textures_tile_seamlessly_and_vary():
    t = procedural_texture(5)
    assert t.shape == (256, 256) and t.dtype == np.float32 and 0 <= t.min() and t.max() <= 1
    assert np.array_equal(t, procedural_texture(5)) and not np.array_equal(t, procedural_texture(6))
    for seed in range(6):
        t = procedural_texture(seed)
        assert _wrap_is_typical(t) and _wrap_is_typical(t.T) and t.std() > 0.05
    ramp = np.tile(np.linspace(0, 1, 256, dtype=np.float32), (256, 1))  # a non-periodic texture
    assert not _wrap_is_typical(ramp)


def test_texture_splits_are_disjoint(tmp_path):
    train, val = TextureSource(split="train"), TextureSource(split="val")
    rng = np.random.default_rng(0)
    a, b = set(train.draw_keys(rng, 300)), set(val.draw_keys(rng, 300))
    assert a and b and not (a & b)
    # the held-out fraction is about ``holdout`` (0.2) of all procedural seeds
    held = np.mean([split_fraction(f"texture-{i}") < 0.2 for i in range(2000)])
    assert 0.17 < held < 0.23
    for i in range(40):
        cv2.imwrite(str(tmp_path / f"t{i:02d}.png"), np.full((8, 8), i * 5, np.uint8))
    ftrain = TextureSource(tmp_path, "train", 0.25)
    fval = TextureSource(tmp_path, "val", 0.25)
    assert ftrain.files and fval.files and not set(ftrain.files) & set(fval.files)
    assert len(ftrain.files) + len(fval.files) == 40
    assert ftrain.get("file:0").shape == (256, 256)
    listed = sorted(tmp_path.glob("*.png"))
    ltrain, lval = TextureSource(listed, "train", 0.25), TextureSource(listed, "val", 0.25)
    assert set(ltrain.files) == set(ftrain.files) and set(lval.files) == set(fval.files)  # same hash keys
    with pytest.raises(UserError):
        TextureSource(tmp_path / "missing")


def test_build_dataset_synthetic():
    ds = build_dataset("synthetic", length=3, seed=2, size=(64, 48), texture_split="train")
    assert len(ds) == 3
    s = ds[1]
    assert set(s) == DEPTH_KEYS and s["image0"].shape == (1, 48, 64)
    assert torch.equal(s["image0"], render_pair(2, 1, 64, 48, 0.5, TextureSource(split="train"))["image0"])
    batch = torch.utils.data.default_collate([ds[0], ds[2]])
    assert batch["image0"].shape == (2, 1, 48, 64)


@pytest.mark.slow
def test_render_speed_320x240():
    render_pair(0, 0)  # warm-up (texture generation, imports)
    ts = TextureSource(split="val")
    t = time.process_time()  # CPU time: robust to other jobs on a shared machine
    for i in range(5):
        render_pair(0, i, textures=ts)
    assert (time.process_time() - t) / 5 < 0.5


def test_depth_ground_truth_aligns_image_content_to_a_quarter_pixel():
    """The depth/pose warp of the rendered pairs agrees with their pixels: image 1 sampled at the warped
    points matches image 0 best with no shift, and a quarter-pixel shift either way is measurably
    worse (the fine supervision's sub-pixel targets depend on it)."""
    from affineformer.training.supervision import warp_points

    ds = build_dataset("synthetic", size=(192, 160), seed=5, length=2, difficulty=0.3, photometric=False,
                       supersample=4)
    err = {}
    for i in range(len(ds)):
        s = ds[i]
        batch = {k: (v[None] if torch.is_tensor(v) else v) for k, v in s.items()}
        h, w = s["image0"].shape[-2:]
        ys, xs = np.mgrid[4 : h - 4 : 2, 4 : w - 4 : 2]
        pts = torch.tensor(np.stack([xs.ravel(), ys.ravel()], 1), dtype=torch.float32)
        q, valid = warp_points(batch, pts, torch.zeros(len(pts), dtype=torch.long), src=0)
        q = q.numpy()
        ok = valid.numpy() & (q[:, 0] > 3) & (q[:, 0] < w - 4) & (q[:, 1] > 3) & (q[:, 1] < h - 4)
        p = pts.numpy()[ok].astype(int)
        a = s["image0"][0].numpy()[p[:, 1], p[:, 0]]
        for d in ((0, 0), (0.25, 0), (-0.25, 0), (0, 0.25), (0, -0.25)):
            m = (q[ok] + d).astype(np.float32)
            b = cv2.remap(s["image1"][0].numpy(), m[None, :, 0], m[None, :, 1], cv2.INTER_LINEAR)[0]
            err[d] = err.get(d, 0.0) + float(np.median(np.abs(a - b)))
    assert all(err[(0, 0)] < 0.9 * e for d, e in err.items() if d != (0, 0)), err
