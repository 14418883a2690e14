"""Known-answer tests of the scene families (affineformer.data.scene_families): exact depth and pose
in every family, the shading formula, relighting that changes appearance only, the viewpoint range,
and the held-back family kept out of training."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from affineformer.data import build_dataset
from affineformer.data import scene_families as sf
from affineformer.data.synthetic import Box, Scene, render_pair
from affineformer.errors import UserError
from test_synthetic import check_depth_and_pose

NEW_FAMILIES = ("clutter", "street", "plaza")


def _rotation_deg(sample: dict) -> float:
    R = sample["T_0to1"][:3, :3].double().numpy()
    return math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


@pytest.mark.parametrize("name", NEW_FAMILIES)
def test_depth_and_pose_are_exact_in_every_family(name):
    """A view-0 pixel moved by depth, K and pose lands on the same surface point (surface id and
    surface coordinates) in view 1, or something nearer hides it there; the sky has no depth."""
    pair = render_pair(4, 1, width=160, height=120, difficulty=0.7, debug=True, family=name)
    # relative tolerances: K is stored in float32, and the far ground at grazing angles reaches kilometres
    c0, visible, _, _, _ = check_depth_and_pose(pair, depth_abs=0.0, depth_rel=1e-5, uv_rel=1e-5)
    assert ((c0["surface"] < 0) == (c0["depth"] == 0)).all()
    assert visible.sum() > 300


def test_lambert_shade_known_answers():
    """A face turned to the light is fully lit, the opposite face gets the ambient share, the ground
    under a light at 30 degrees of elevation ``AMBIENT + (1 - AMBIENT) sin 30``."""
    box = Box(np.array([0.0, 0.0, 5.0]), np.array([1.0, 1.0, 1.0]), 0.0)
    scene = Scene(np.array([1]), np.array([1.5]), (box,), np.zeros(7, np.int64), np.ones(7),
                  np.zeros((7, 2)), np.ones(7))
    up = np.array([[0.0, -1.0, 0.0]])
    el = math.radians(30.0)
    to_light = np.array([math.cos(el), -math.sin(el), 0.0])  # towards +x and up
    shade = sf.lambert_shade(scene, up, to_light)
    assert shade[0] == pytest.approx(sf.AMBIENT + (1 - sf.AMBIENT) * 0.5)
    # box faces: 2 * axis + side (side 1 = positive axis): +x faces the light by cos 30
    assert shade[1 + 1] == pytest.approx(sf.AMBIENT + (1 - sf.AMBIENT) * math.cos(el))
    assert shade[1 + 0] == pytest.approx(sf.AMBIENT)  # -x: away from the light
    assert shade[1 + 2] == pytest.approx(sf.AMBIENT + (1 - sf.AMBIENT) * 0.5)  # -y is up


def test_relighting_changes_appearance_not_geometry(monkeypatch):
    """The same pair with and without a second light: identical cameras and depth, different pixels
    in view 1 only."""
    def rendered(relight: float) -> dict:
        fam = sf.SceneFamily("street", "street", (5.0, 55.0), 20.0, relight)
        monkeypatch.setitem(sf.FAMILIES, "street", fam)
        return render_pair(8, 2, width=96, height=72, difficulty=0.5, family="street")

    lit, relit = rendered(0.0), rendered(1.0)
    for k in ("depth0", "depth1", "K0", "K1", "T_0to1"):
        assert torch.equal(lit[k], relit[k])
    assert torch.equal(lit["image0"], relit["image0"])
    assert (lit["image1"] - relit["image1"]).abs().mean() > 0.01


@pytest.mark.parametrize("name", NEW_FAMILIES)
def test_difficulty_reaches_sixty_degrees(name):
    def rotations(difficulty: float) -> list[float]:
        return [_rotation_deg(render_pair(2, i, 48, 36, difficulty, family=name)) for i in range(4)]

    easy, hard = rotations(0.0), rotations(1.0)
    assert np.mean(easy) < 15.0 and np.mean(hard) > 40.0


def test_room_family_is_the_original_stream():
    """Pair 0 of the validation stream 777 renders byte for byte as it did before the families
    existed (SHA-1 of its images, depths and pose, recorded with the renderer of commit 01fedf8), and
    ``family="room"`` is that stream."""
    import hashlib

    s = render_pair(777, 0, 160, 120, 0.3)
    keys = ("image0", "image1", "depth0", "depth1", "T_0to1")
    parts = [np.ascontiguousarray(s[k].numpy()).tobytes() for k in keys]
    assert hashlib.sha1(b"".join(parts)).hexdigest() == "2876beb06a48de7cb90bba6acb16ef31d896e7f3"
    a = render_pair(11, 4, width=80, height=64)
    b = render_pair(11, 4, width=80, height=64, family="room")
    for k in ("image0", "image1", "depth0", "T_0to1"):
        assert torch.equal(a[k], b[k])
    assert a["pair_names"][0] == "synthetic/11/4/0"


def test_dataset_draws_families_and_refuses_the_held_out_one():
    ds = build_dataset("synthetic", length=12, seed=3, size=(64, 48), family={"room": 1.0, "street": 1.0})
    names = [ds.family_of(i) for i in range(12)]
    assert set(names) == {"room", "street"}
    i = names.index("street")
    expected = render_pair(3, i, 64, 48, 0.5, ds.textures, family="street")
    assert torch.equal(ds[i]["image0"], expected["image0"])
    with pytest.raises(UserError, match="held out"):
        build_dataset("synthetic", length=2, seed=3, size=(64, 48), family="plaza")
    with pytest.raises(UserError, match="unknown scene family"):
        build_dataset("synthetic", length=2, seed=3, size=(64, 48), family=["room", "forest"])
    with pytest.raises(UserError, match="unknown scene family"):
        render_pair(1, 0, 48, 36, family="forest")
    assert "plaza" not in sf.TRAIN_FAMILIES


def test_plaza_benchmark_pairs():
    from affineformer.evaluation.benchmarks import build_benchmark

    bench = build_benchmark("pose", "synthetic-plaza", None, 2)
    assert bench.name == "synthetic-plaza" and len(bench) == 2
    p = bench.load(bench.keys[-1])
    assert p.name.startswith("synthetic-plaza/") and p.image0.shape == (384, 512)
    assert p.T_0to1.shape == (4, 4) and not np.allclose(p.T_0to1[:3, 3], 0)
