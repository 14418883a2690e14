"""Real-photo benchmark: pair statistics on a hand-made scene model, the benchmark reader with pairs of
different scenes, the runner's non-overlap count, and the COLMAP pseudo ground truth on a rendered
sequence whose poses are known."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from affineformer.data.real import scenes_of
from affineformer.data.real.pseudo_gt import PairRule, SceneModel, pair_statistics, pose_spread, select_pairs
from affineformer.evaluation.real import RealPose
from affineformer.evaluation.runner import EvalConfig, evaluate, format_table
from affineformer.methods import build_method


def _look_at(c: np.ndarray, target: np.ndarray) -> np.ndarray:
    from affineformer.data.synthetic import look_at

    return look_at(np.asarray(c, float), np.asarray(target, float))


def _model(centres, points, seen, K=None, size=(320, 240)) -> SceneModel:
    """A scene model with cameras at ``centres`` looking at the origin; ``seen[i]`` point indices of i."""
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]) if K is None else K
    T = np.stack([_look_at(c, [0.0, 0.0, 0.0]) for c in centres])
    oi = np.concatenate([np.full(len(s), i) for i, s in enumerate(seen)])
    op = np.concatenate([np.asarray(s) for s in seen])
    return SceneModel(
        names=[f"im{i}.png" for i in range(len(centres))],
        K=np.stack([K] * len(centres)),
        T_cw=T,
        sizes=np.array([size] * len(centres)),
        points=np.asarray(points, float),
        obs_image=oi,
        obs_point=op,
        obs_xy=np.zeros((len(oi), 2)),
        stats={"registered": len(centres)},
    )


def test_pair_statistics_known_answer():
    # cameras 10 m from the origin, 20 deg apart about it; every point at the origin's neighbourhood
    a = math.radians(20.0)
    centres = [[0.0, 0.0, -10.0], [10 * math.sin(a), 0.0, -10 * math.cos(a)], [0.0, 0.0, -10.0001]]
    points = np.zeros((100, 3))
    seen = [np.arange(0, 100), np.arange(0, 60), np.arange(50, 100)]
    m = _model(centres, points, seen)
    s = pair_statistics(m, 0, 1)
    assert s["shared"] == 60 and s["overlap"] == pytest.approx(1.0)  # 60 shared of min(100, 60)
    assert s["angle_deg"] == pytest.approx(20.0, abs=1e-6)
    s12 = pair_statistics(m, 1, 2)
    assert s12["shared"] == 10 and s12["overlap"] == pytest.approx(10 / 50)
    # the pair of nearly coincident cameras (0, 2) has no triangulation angle: refused by the rule
    keep = select_pairs(m, PairRule(min_shared=10, min_angle_deg=2.0))
    assert [(p["i"], p["j"]) for p in keep] == [(1, 2), (0, 1)]  # sorted by overlap


def _rotation_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def test_pose_spread_known_answer_and_pairs_above_it_refused():
    a = math.radians(20.0)
    centres = [[0.0, 0.0, -10.0], [10 * math.sin(a), 0.0, -10 * math.cos(a)], [-10 * math.sin(a), 1.0, -10.0]]
    m = _model(centres, np.zeros((100, 3)), [np.arange(100)] * 3)
    poses = {n: m.T_cw[k] for k, n in enumerate(m.names)}
    # a repeat in another gauge (rotated, shifted and scaled world) has the same relative poses
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = 2.0 * _rotation_y(30.0), [1.0, -2.0, 3.0]
    S = np.diag([2.0, 2.0, 2.0, 1.0])
    gauge = {n: S @ T @ np.linalg.inv(G) for n, T in poses.items()}  # world scaled by 2 with the gauge
    spread = pose_spread(m, [gauge])
    assert max(spread.values()) < 1e-6
    # a repeat where camera 1 is turned by 0.7 deg about its own centre: its pairs move by 0.7 deg
    turned = dict(poses)
    T1 = poses["im1.png"].copy()
    c1 = m.centre(1)
    T1[:3, :3] = _rotation_y(0.7) @ T1[:3, :3]
    T1[:3, 3] = -T1[:3, :3] @ c1
    turned["im1.png"] = T1
    spread = pose_spread(m, [gauge, turned])
    assert spread[(0, 1)] == pytest.approx(0.7, abs=1e-6) and spread[(1, 2)] == pytest.approx(0.7, abs=1e-6)
    assert spread[(0, 2)] < 1e-6
    # a repeat that did not register camera 2: its pairs have no known spread
    missing = {n: T for n, T in poses.items() if n != "im2.png"}
    assert pose_spread(m, [missing])[(0, 2)] == math.inf
    rule = PairRule(min_shared=10, min_angle_deg=2.0, max_spread_deg=0.5)
    assert len(select_pairs(m, rule)) == 3
    kept = select_pairs(m, rule, spread)
    assert [(p["i"], p["j"]) for p in kept] == [(0, 2)] and kept[0]["spread_deg"] < 1e-6
    assert len(select_pairs(m, PairRule(min_shared=10, min_angle_deg=2.0, max_spread_deg=1.0), spread)) == 3


def _tiny_cache(tmp_path, split="test"):
    """A cache in the build's layout: per scene two rendered-texture images, an exact model, one pair."""
    from affineformer.data.real import scenes_of

    rng = np.random.default_rng(0)
    for name in [s.name for s in scenes_of(split)]:
        root = tmp_path / name / "images"
        root.mkdir(parents=True)
        m = _model([[-0.5, 0.0, -8.0], [0.5, 0.0, -8.0]], np.zeros((1, 3)), [[0], [0]], size=(960, 720))
        for n in m.names:
            img = cv2.resize(
                (rng.random((90, 120)) * 255).astype(np.uint8), (960, 720), interpolation=cv2.INTER_CUBIC
            )
            cv2.imwrite(str(root / n), img)
        m.save(tmp_path / name / "model.npz")
        pairs = [
            {
                "i": 0,
                "j": 1,
                "shared": 1,
                "overlap": 1.0,
                "angle_deg": 7.0,
                "name0": "im0.png",
                "name1": "im1.png",
            }
        ]
        (tmp_path / name / "pairs.json").write_text(json.dumps({"pairs": pairs, "manifest": {}}))
    return tmp_path


def test_real_benchmark_reader_resizes_keeps_ground_truth_and_adds_pairs_of_different_scenes(tmp_path):
    bench = RealPose(_tiny_cache(tmp_path), split="test")
    pose_pairs = [p for p in bench if p.info["overlap"]]
    other = [p for p in bench if not p.info["overlap"]]
    n = len(scenes_of("test"))
    assert n >= 2 and len(pose_pairs) == n  # one pair per scene in this cache
    assert len(other) == 2 * n * (n - 1) // 2  # two images per scene: two pairs per pair of scenes
    assert all(p.info["scene"].count("+") == 1 for p in other)
    p = next(p for p in pose_pairs if p.info["scene"] == "kapture-maupertuis")
    assert p.image0.shape == (480, 640)  # longest side 640
    np.testing.assert_allclose(p.scale0, [1.5, 1.5])
    m = SceneModel.load(tmp_path / "kapture-maupertuis" / "model.npz")
    np.testing.assert_allclose(p.T_0to1, m.T_cw[1] @ np.linalg.inv(m.T_cw[0]))
    np.testing.assert_allclose(p.K0, m.K[0])  # evaluated in the undistorted image's own frame
    assert other[0].T_0to1 is None and other[0].name.startswith("nonoverlap/")


def test_runner_counts_matches_on_pairs_of_different_scenes(tmp_path):
    bench = RealPose(_tiny_cache(tmp_path), split="test")
    res = evaluate(bench, [build_method("sift")], EvalConfig(), progress=False)
    m = res["methods"]["sift"]
    n = len(scenes_of("test"))
    assert res["num_pairs"] == n and res["num_nonoverlap_pairs"] == n * (n - 1)
    assert len(m["per_pair"]) == n and len(m["nonoverlap_per_pair"]) == n * (n - 1)
    # independent random textures: SIFT's ratio test lets almost nothing through
    assert m["nonoverlap_matches"] == np.mean([r["num_matches"] for r in m["nonoverlap_per_pair"]])
    assert "#m/no-ovl" in format_table(res)
    assert list(m["per_scene"]) == [s.name for s in scenes_of("test")] and "per scene" in format_table(res)


def test_per_scene_auc_known_answer():
    from affineformer.evaluation.runner import per_scene_auc

    pairs = ["a/p0", "b/p0", "a/p1", "nonoverlap/x"]
    out = per_scene_auc(pairs[:3], np.array([0.0, 2.5, np.inf]))
    assert list(out) == ["a", "b"] and out["a"]["pairs"] == 2 and out["b"]["pairs"] == 1
    assert out["a"]["auc@5"] == pytest.approx(50.0) and out["a"]["auc@20"] == pytest.approx(50.0)
    # one pair at 2.5 deg: the trapezoid's recall ramps from (0, 0) to (2.5, 1), so AUC@t = 1 - 1.25 / t
    assert [out["b"][f"auc@{t}"] for t in (5, 10, 20)] == pytest.approx([75.0, 87.5, 93.75])
    assert per_scene_auc(["p0", "p1"], np.zeros(2)) == {}


def test_real_benchmark_not_built_is_a_user_error(tmp_path):
    from affineformer.errors import UserError

    with pytest.raises(UserError, match="build_real_benchmark"):
        RealPose(tmp_path, split="val")


def test_isotonic_calibration_known_answer_and_lower_calibration_error():
    from affineformer.inference import calibration

    # hand-worked pool-adjacent-violators: scores 1..6 with labels 1 0 1 1 0 1 pool (1,0) and (1,0)
    x, y = calibration.isotonic_fit(np.arange(1.0, 7.0), np.array([1, 0, 1, 1, 0, 1], bool))
    np.testing.assert_allclose(y, [0.5, 2 / 3, 1.0])
    np.testing.assert_allclose(x, [1.5, 4.0, 6.0])
    # a score whose true precision is score**3: the map recovers it and removes the calibration error
    rng = np.random.default_rng(0)
    s = rng.random(20000)
    ok = rng.random(20000) < s**3
    knots = calibration.thin_knots(*calibration.isotonic_fit(s, ok))
    assert len(knots[0]) <= calibration.MAX_KNOTS and np.all(np.diff(knots[1]) >= 0)
    np.testing.assert_allclose(calibration.apply(knots, [0.5, 0.9]), [0.125, 0.729], atol=0.05)
    raw = calibration.expected_calibration_error(s, ok)
    assert raw > 0.2 and calibration.expected_calibration_error(calibration.apply(knots, s), ok) < 0.03


def _rendered_walk(folder, n: int, w: int, h: int) -> tuple[list[np.ndarray], np.ndarray]:
    """``n`` rendered ``w x h`` views ``v00.png``... of a textured 3D scene into ``folder``, the camera
    on a sideways walk with height and depth changes (depth changes make the focal length observable);
    the true world-to-camera poses and ``K``."""
    from affineformer.data.synthetic import TextureAtlas, _clear_boxes, intrinsics, render_view, sample_scene
    from affineformer.data.textures import TextureSource

    rng = np.random.default_rng(3)
    textures = TextureSource(split="val")
    keys = textures.draw_keys(rng, 12)
    scene, used = sample_scene(rng, keys)
    K = intrinsics(0.9 * w, w, h)
    target = np.array([0.0, scene.ground - 0.8, 7.0])
    centres = [
        np.array([-1.5 + 3.0 * k / (n - 1), -0.3 * math.sin(13 * k / n), 1.5 * math.sin(9 * k / n)])
        for k in range(n)
    ]
    scene = _clear_boxes(scene, centres)
    atlas = TextureAtlas.build([textures.get(keys[k]) for k in used])
    T_true = [_look_at(c, target) for c in centres]
    folder.mkdir(parents=True)
    for k, T in enumerate(T_true):
        img = render_view(scene, atlas, K, T, w, h)["image"]
        cv2.imwrite(str(folder / f"v{k:02d}.png"), np.round(img * 255).astype(np.uint8))
    return T_true, K


def test_pseudo_ground_truth_recovers_the_poses_of_a_rendered_sequence(tmp_path):
    """COLMAP (SIFT, mapping, bundle adjustment, undistortion) on 16 rendered views of a textured 3D
    scene with known cameras: every view registers and the relative poses match the truth."""
    from affineformer.data.real.pseudo_gt import reconstruct, repeat_poses
    from affineformer.evaluation.metrics import relative_pose_error

    n = 16
    T_true, K = _rendered_walk(tmp_path / "images", n, 640, 480)
    # one thread: COLMAP is deterministic for a seed only at a fixed thread count (a multithreaded run
    # once registered one view 75 deg off)
    model, undistorted = reconstruct(tmp_path / "images", tmp_path / "work", num_threads=1)
    assert model.stats["registered"] == n and model.stats["mean_reprojection_error_px"] < 0.5
    assert len(list(undistorted.iterdir())) == n
    assert abs(model.K[0, 0, 0] / K[0, 0] - 1) < 0.01  # the focal length, estimated, within 1 %
    index = [int(name[1:3]) for name in model.names]

    def error(i: int, j: int) -> tuple[float, float]:
        true = T_true[index[j]] @ np.linalg.inv(T_true[index[i]])
        est = model.relative_pose(i, j)
        return relative_pose_error(true, est[:3, :3], est[:3, 3])

    # the benchmark's pairs (>= 2 deg triangulation angle): rotation and translation direction within
    # 0.2 deg on the median pair, within 0.5 / 1 deg on the worst
    pairs = select_pairs(model)
    assert len(pairs) >= 30
    err = np.array([error(p["i"], p["j"]) for p in pairs])
    assert np.all(np.median(err, axis=0) < 0.2)
    assert err[:, 0].max() < 0.5 and err[:, 1].max() < 1.0
    # the same reconstruction with another seed (as the build measures every evaluation scene): on this
    # well-posed sequence its relative poses stay within the rule's 1 deg, so no pair is refused
    repeats = repeat_poses(tmp_path / "images", tmp_path / "repeats", model.names, [1], num_threads=1)
    assert len(repeats[0]) == n
    spread = pose_spread(model, repeats)
    assert np.median([spread[(p["i"], p["j"])] for p in pairs]) < 0.2
    assert len(select_pairs(model, PairRule(), spread)) == len(pairs)


def test_build_of_an_evaluation_scene_is_repeatable_and_measures_its_spread(tmp_path):
    """The build end to end on a photo scene in a wheel (rendered views): one COLMAP thread, the
    ground truth's spread over the other seeds in the manifest and on every pair, and a rebuild that
    gives the same poses and pairs to the bit."""
    import zipfile

    from affineformer.data.real.build import build_scene
    from affineformer.data.real.sources import RealScene

    _rendered_walk(tmp_path / "views", 10, 480, 360)
    downloads = tmp_path / "cache" / "downloads"
    downloads.mkdir(parents=True)
    with zipfile.ZipFile(downloads / "walkscene-1.0-py3-none-any.whl", "w") as z:
        for f in sorted((tmp_path / "views").iterdir()):
            z.write(f, f"walkscene/images/{f.name}")
    scene = RealScene(
        name="walk", split="test", spec="walkscene==1.0", archive="wheel", member="walkscene/images",
        kind="photos", licence="test", description="rendered walk",
    )
    entry = build_scene(scene, tmp_path / "cache", PairRule(min_shared=30))
    spread = entry["ground_truth_spread"]
    assert spread["seeds"] == [0, 1, 2] and spread["refused_pairs"] == 0 and spread["max_deg"] < 1.0
    doc = json.loads((tmp_path / "cache" / "walk" / "pairs.json").read_text())
    assert len(doc["pairs"]) == entry["pairs"] >= 10
    assert all(0.0 <= p["spread_deg"] <= 1.0 for p in doc["pairs"])
    built = sorted(x.name for x in (tmp_path / "cache" / "walk").iterdir())
    assert built == ["images", "model.npz", "pairs.json"]  # no scratch folder left behind
    first = SceneModel.load(tmp_path / "cache" / "walk" / "model.npz")
    assert first.stats["registered"] == 10
    build_scene(scene, tmp_path / "cache", PairRule(min_shared=30), force=True)
    again = SceneModel.load(tmp_path / "cache" / "walk" / "model.npz")
    np.testing.assert_array_equal(first.T_cw, again.T_cw)
    assert json.loads((tmp_path / "cache" / "walk" / "pairs.json").read_text())["pairs"] == doc["pairs"]


def test_cli_eval_pose_real_split(tmp_path, capsys):
    from affineformer import cli

    cache = _tiny_cache(tmp_path / "cache")
    out = tmp_path / "out"
    rc = cli.main(
        [
            "eval",
            "pose",
            "--benchmark",
            "real",
            "--split",
            "test",
            "--data-root",
            str(cache),
            "--methods",
            "sift",
            "--quiet",
            "--output",
            str(out),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "real-test (pose)" in text and "#m/no-ovl" in text
    res = json.loads((out / "results.json").read_text())
    assert res["num_nonoverlap_pairs"] > 0 and "nonoverlap_matches" in res["methods"]["sift"]
    assert (
        cli.main(
            [
                "eval",
                "pose",
                "--benchmark",
                "real",
                "--split",
                "val",
                "--data-root",
                str(cache),
                "--methods",
                "sift",
                "--quiet",
            ]
        )
        == 2
    )  # val scenes not built in that cache
