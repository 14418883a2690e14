"""Evaluation protocols: AUC, pose error, estimators, readers of the upstream layouts, the runner."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from affineformer import cli
from affineformer.errors import UserError
from affineformer.evaluation import metrics
from affineformer.evaluation.benchmarks import PosePair, resize_scale_matrix, subsample
from affineformer.evaluation.readers import HPatches, MegaDepth1500, ScanNet1500
from affineformer.evaluation.runner import EvalConfig, MethodRecord, evaluate, evaluate_pair, save_results
from affineformer.evaluation.synthetic import SyntheticHomography
from affineformer.methods import build_method


def rotation(axis, deg: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    return cv2.Rodrigues(axis / np.linalg.norm(axis) * np.radians(deg))[0]


def pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def texture(h: int, w: int, seed: int) -> np.ndarray:
    """Multi-scale blurred noise with blobs, float32 in [0, 1]: rich in corners at all scales."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for cell, amp in ((64, 1.0), (16, 0.7), (4, 0.5), (1, 0.25)):
        small = rng.random((h // cell + 1, w // cell + 1)).astype(np.float32)
        interp = cv2.INTER_CUBIC if cell > 1 else cv2.INTER_NEAREST
        img += amp * cv2.resize(small, (w, h), interpolation=interp)
    for _ in range(h * w // 4000):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(img, c, int(rng.integers(3, 20)), float(rng.uniform(0, 3)), -1)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    return (img - img.min()) / (img.max() - img.min())


# ----------------------------------------------------------------------------- AUC and pose error


def test_auc_hand_worked_example():
    # sorted errors 1, 3, 7, inf -> recall 1/4 per pair; curve (0,0) (1,.25) (3,.5) then held to t.
    # t=5: 0.5*1*0.25 + 2*(0.25+0.5)/2 + 2*0.5 = 1.875 -> /5 = 0.375
    # t=10: 0.125 + 0.75 + 4*(0.5+0.75)/2 + 3*0.75 = 5.625 -> /10 = 0.5625
    auc = metrics.error_auc([7.0, np.inf, 1.0, 3.0], [5, 10])
    assert auc[5.0] == pytest.approx(0.375)
    assert auc[10.0] == pytest.approx(0.5625)
    assert metrics.error_auc([0.0, 0.0], [5])[5.0] == pytest.approx(1.0)
    assert metrics.error_auc([np.inf, 30.0], [5, 10, 20]) == {5.0: 0.0, 10.0: 0.0, 20.0: 0.0}
    with pytest.raises(ValueError):
        metrics.error_auc([np.nan], [5])


def test_pose_error_known_values_and_translation_invariance():
    R_gt, t_gt = rotation([0, 1, 0], 10.0), np.array([1.0, 0.2, -0.3])
    T = pose(R_gt, t_gt)
    assert metrics.pose_error(T, R_gt, t_gt) == pytest.approx(0.0, abs=1e-5)
    R = rotation([0, 1, 0], 13.0)
    assert metrics.relative_pose_error(T, R, t_gt)[0] == pytest.approx(3.0, abs=1e-6)
    t_off = rotation([0, 0, 1], 4.0) @ t_gt  # 4 degrees off in direction
    base = metrics.pose_error(T, R_gt, t_off)
    assert base == pytest.approx(metrics.angle_error_translation(t_off, t_gt))
    for s in (-1.0, 0.01, 7.5, -300.0):  # sign and scale of t are unobservable
        assert metrics.pose_error(T, R_gt, s * t_off) == pytest.approx(base, abs=1e-9)
    assert metrics.pose_error(T, None, None) == np.inf
    assert metrics.angle_error_translation([0, 0, 0], t_gt) == np.inf


def _two_view_points(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    X = rng.uniform([-2, -1.5, 4], [2, 1.5, 9], (n, 3))
    K0 = np.array([[520.0, 0, 320], [0, 510, 240], [0, 0, 1]])
    K1 = np.array([[480.0, 0, 300], [0, 470, 250], [0, 0, 1]])
    T = pose(rotation([0.1, 1, 0.05], 12.0), [1.6, 0.1, 0.3])
    p0 = X @ K0.T
    X1 = X @ T[:3, :3].T + T[:3, 3]
    p1 = X1 @ K1.T
    return p0[:, :2] / p0[:, 2:], p1[:, :2] / p1[:, 2:], K0, K1, T


def test_epipolar_precision_counts_correct_matches():
    k0, k1, K0, K1, T = _two_view_points(100, seed=3)
    k1_bad = k1.copy()
    k1_bad[:25] += [40.0, -30.0]  # a quarter moved off their epipolar lines
    d = metrics.symmetric_epipolar_distance(k0, k1, K0, K1, T)
    assert np.all(d < 1e-12)
    assert metrics.epipolar_precision(k0, k1_bad, K0, K1, T, 5e-4) == pytest.approx(0.75)
    assert metrics.epipolar_precision(k0[:0], k1[:0], K0, K1, T) == 0.0


def test_degenerate_input_is_a_failed_pair_not_a_crash():
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    T = pose(np.eye(3), [1.0, 0, 0])
    # (degenerate fits: tests/test_ransac.py)
    assert metrics.corner_error(None, np.eye(3), 640, 480) == np.inf
    # Through the runner: a blank image gives ORB no keypoints -> failed pair, precision 0.
    blank = np.full((240, 320), 0.5, np.float32)
    pair = PosePair("blank", blank, blank, K, K, T)
    rec = MethodRecord("orb")
    evaluate_pair(build_method("orb"), pair, EvalConfig(), rec)
    assert rec.errors == [np.inf] and rec.num_matches == [0] and rec.precision[5e-4] == [0.0]


def test_corner_error_and_convention():
    H_gt = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    assert metrics.corner_error(np.eye(3), H_gt, 640, 480) == pytest.approx(2.0)
    np.testing.assert_allclose(metrics.image_corners(640, 480), [[0, 0], [639, 0], [639, 479], [0, 479]])
    # 2x zoom about the origin: the corner errors are the distances of the corners themselves.
    S = np.diag([2.0, 2.0, 1.0])
    expected = np.mean(np.linalg.norm(metrics.image_corners(640, 480), axis=1))
    assert metrics.corner_error(S, np.eye(3), 640, 480) == pytest.approx(expected)


# ----------------------------------------------------------------------------- SIFT on known geometry


def render_room(K: np.ndarray, T_w2c: np.ndarray, textures, size=(480, 360)) -> np.ndarray:
    """Camera view of a textured room corner in the camera-0 frame: back wall z = 10, ground
    y = 0.8 and left wall x = -2.5, 12 m of texture per map, each pixel showing the nearest plane."""
    W, H = size
    R, t = T_w2c[:3, :3], T_w2c[:3, 3]
    m = 12.0 / textures[0].shape[0]  # metres per texel
    # (plane axis, offset, the two in-plane world axes, where texel (0, 0) lies on them)
    planes = ((2, 10.0, (0, 1), (-6.0, -6.0)), (1, 0.8, (0, 2), (-6.0, 0.0)), (0, -2.5, (2, 1), (0.0, -6.0)))
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    rays = np.stack([xs, ys, np.ones_like(xs)], -1) @ np.linalg.inv(K).T @ R  # world ray directions
    centre = -R.T @ t
    best = np.full((H, W), np.inf)
    out = np.zeros((H, W), np.float32)
    for tex, (axis, offset, (a, b), origin) in zip(textures, planes, strict=True):
        A = np.array([[m, 0, origin[0]], [0, m, origin[1]], [0, 0, 1]])  # texel -> plane metres
        Hp = K @ np.stack([R[:, a], R[:, b], offset * R[:, axis] + t], 1) @ A
        view = cv2.warpPerspective(tex, Hp, (W, H), flags=cv2.INTER_LINEAR)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (offset - centre[axis]) / rays[..., axis]
        s = np.where(s > 0, s, np.inf)
        nearer = s < best
        out[nearer], best[nearer] = view[nearer], s[nearer]
    return out


def test_sift_recovers_known_pose_of_room_scene():
    K = np.array([[400.0, 0, 239.5], [0, 400.0, 179.5], [0, 0, 1]])
    T1 = pose(rotation([0.05, 1, 0.02], 8.0), [-1.2, 0.0, 0.5])
    textures = [texture(1200, 1200, seed) for seed in range(3)]
    img0, img1 = render_room(K, np.eye(4), textures), render_room(K, T1, textures)
    pair = PosePair("room", img0, img1, K, K, T1)
    rec = MethodRecord("sift")
    evaluate_pair(build_method("sift"), pair, EvalConfig(), rec)
    assert rec.num_matches[0] > 200
    assert rec.errors[0] < 1.0
    assert rec.precision[5e-4][0] > 0.8


def test_sift_recovers_pose_of_rendered_synthetic_scene():
    synthetic = pytest.importorskip("affineformer.data.synthetic")
    s = synthetic.render_pair(4, 0, 320, 240, difficulty=0.25)
    K0, K1, T = (s[k].numpy().astype(np.float64) for k in ("K0", "K1", "T_0to1"))
    pair = PosePair("render", s["image0"][0].numpy(), s["image1"][0].numpy(), K0, K1, T)
    rec = MethodRecord("sift")
    evaluate_pair(build_method("sift"), pair, EvalConfig(), rec)
    assert rec.errors[0] < 1.0


def test_sift_on_synthetic_homography_benchmark():
    bench = SyntheticHomography(max_pairs=2)
    assert len(bench) == 2 and bench.total == 300
    results = evaluate(bench, [build_method("sift")], EvalConfig(), progress=False)
    errs = [r["error"] for r in results["methods"]["sift"]["per_pair"]]
    assert errs[0] is not None and errs[0] < 1.0  # the easiest pair
    # The benchmark is deterministic.
    p_again = SyntheticHomography(max_pairs=2)[0]
    np.testing.assert_array_equal(p_again.image0, bench[0].image0)


# ----------------------------------------------------------------------------- readers


def _write_gray(path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    u8 = np.clip(img * 255, 0, 255).astype(np.uint8)
    assert cv2.imwrite(str(path), cv2.cvtColor(u8, cv2.COLOR_GRAY2BGR))  # colour, as upstream


def test_megadepth_1500_reader(tmp_path):
    w, h = 400, 300
    for name, seed in (("a", 0), ("b", 1), ("c", 2)):
        _write_gray(tmp_path / "Undistorted_SfM/0015/images" / f"{name}.jpg", texture(h, w, seed))
    K = [np.array([[300.0 + 10 * i, 0, 200.5], [0, 310.0, 149.0], [0, 0, 1]]) for i in range(3)]
    P = [pose(rotation([0, 1, 0], 5.0 * i), [0.3 * i, 0, 0]) for i in range(3)]
    pair_infos = np.empty(4, dtype=object)
    for k, ij in enumerate([(0, 1), (1, 2), (0, 1), (0, 2)]):  # (0, 1) twice: a duplicate
        pair_infos[k] = (ij, 0.2, np.zeros((0, 2)))
    paths = np.array([f"Undistorted_SfM/0015/images/{n}.jpg" for n in "abc"] + [None], dtype=object)
    info = tmp_path / "scene_info" / "0015_0.1_0.3.npz"
    info.parent.mkdir()
    np.savez(info, image_paths=paths, depth_paths=np.array([None] * 4, dtype=object),
             intrinsics=np.stack(K + [np.eye(3)]), poses=np.stack(P + [np.eye(4)]), pair_infos=pair_infos)
    bench = MegaDepth1500(tmp_path)
    assert len(bench) == 3  # duplicate removed
    pair = bench[0]
    assert pair.image0.shape == (864, 1152) and pair.image0.dtype == np.float32
    np.testing.assert_allclose(pair.scale0, [w / 1152, h / 864])
    np.testing.assert_allclose(pair.K0, K[0], atol=1e-4)  # evaluated with the original intrinsics
    np.testing.assert_allclose(pair.T_0to1, P[1] @ np.linalg.inv(P[0]), atol=1e-6)
    # A point at original pixel x lies at resized (x + 0.5) / s - 0.5 and maps back exactly.
    x_orig = np.array([[10.0, 20.0], [399.0, 299.0]])
    x_res = (x_orig + 0.5) / pair.scale0 - 0.5
    np.testing.assert_allclose(pair.to_eval_frame(x_res, x_res)[0], x_orig, atol=1e-9)
    assert len(MegaDepth1500(tmp_path, max_pairs=2)) == 2
    with pytest.raises(UserError):
        MegaDepth1500(tmp_path / "missing")


def test_scannet_1500_reader(tmp_path):
    scene = tmp_path / "scene0707_00"
    c2w = [pose(rotation([1, 0, 0], 3.0 * i), [0.1 * i, 0.0, 0.05]) for i in range(2)]
    for frame, i in ((0, 0), (15, 1)):
        _write_gray(scene / "color" / f"{frame}.jpg", texture(484, 648, i))
        (scene / "pose").mkdir(exist_ok=True)
        np.savetxt(scene / "pose" / f"{frame}.txt", c2w[i])
    K = np.array([[577.6, 0, 318.9], [0, 578.7, 242.7], [0, 0, 1]])
    np.savez(tmp_path / "test.npz", name=np.array([[707, 0, 0, 15], [707, 0, 0, 15]]))
    np.savez(tmp_path / "intrinsics.npz", scene0707_00=K)
    bench = ScanNet1500(tmp_path)
    assert len(bench) == 1  # duplicate row removed
    pair = bench[0]
    assert pair.image0.shape == (480, 640)
    np.testing.assert_allclose(pair.K0, K, atol=1e-4)
    np.testing.assert_allclose(pair.T_0to1, np.linalg.inv(c2w[1]) @ c2w[0], atol=1e-6)
    np.testing.assert_allclose(pair.scale0, [1.0, 1.0])
    with pytest.raises(UserError):
        ScanNet1500(tmp_path, pairs=tmp_path / "nope.npz")


def test_hpatches_reader_resizes_and_drops_big_sequences(tmp_path):
    w, h = 600, 400
    base = texture(h, w, 5)
    H_t = np.array([[1.0, 0, 10.0], [0, 1.0, 0.0], [0, 0, 1]])  # 10 px to the right, original pixels
    for seq in ("i_ajuntament", "v_bird", "v_talent"):
        d = tmp_path / seq
        _write_gray(d / "1.ppm", base)
        for k in (2, 3):
            _write_gray(d / f"{k}.ppm", cv2.warpPerspective(base, H_t, (w, h)))
            np.savetxt(d / f"H_1_{k}", H_t)
    (tmp_path / "v_bird" / "H_1_3").unlink()  # a pair without its homography is skipped
    bench = HPatches(tmp_path)
    # v_talent is one of the 8 dropped sequences
    assert [p.name for p in bench] == ["i_ajuntament/1-2", "i_ajuntament/1-3", "v_bird/1-2"]
    pair = bench[0]
    assert pair.image0.shape == (480, 720)
    # 10 original pixels at 1.2 resized pixels per original pixel = exactly 12 px (pixel-centre convention).
    np.testing.assert_allclose(pair.H_0to1, [[1, 0, 12.0], [0, 1, 0], [0, 0, 1]], atol=1e-9)
    np.testing.assert_allclose(resize_scale_matrix(2.0, 2.0) @ [0.0, 0.0, 1.0], [0.5, 0.5, 1.0])
    with pytest.raises(UserError):
        HPatches(tmp_path / "v_bird" / "nothing")


def test_subsample_spreads_evenly():
    assert subsample(list(range(10)), 3) == [0, 4, 9]  # round(4.5) = 4 (banker's rounding)
    assert subsample(list(range(5)), None) == [0, 1, 2, 3, 4]
    assert subsample(list(range(5)), 50) == [0, 1, 2, 3, 4]


# ----------------------------------------------------------------------------- CLI and outputs


def test_cli_eval_homography_writes_results(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["eval", "homography", "--benchmark", "synthetic", "--methods", "sift,orb", "--max-pairs", "2"]
    rc = cli.main(argv + ["--output", str(out), "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "AUC@3px" in text and "sift" in text and "orb" in text
    res = json.loads((out / "results.json").read_text())
    assert set(res["methods"]) == {"sift", "orb"}
    for m in res["methods"].values():
        assert {"auc@1px", "auc@3px", "auc@5px", "auc@10px", "seconds_per_pair", "per_pair"} <= set(m)
        assert len(m["per_pair"]) == 2
    assert (out / "error_recall.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in out.iterdir()) == ["error_recall.png", "results.json"]  # no leftovers


def test_save_results_pose_keys(tmp_path):
    from affineformer.evaluation.runner import summarise

    class Bench:
        name, task, total = "toy", "pose", 3

        def __len__(self):
            return 3

    rec = MethodRecord("m", pairs=["a", "b", "c"], errors=[1.0, 3.0, np.inf], rot_errors=[1.0, 3.0, np.inf],
                       trans_errors=[0.5, 0.5, np.inf], num_matches=[10, 20, 0], num_inliers=[8, 9, 0],
                       precision={5e-4: [1.0, 0.5, 0.0], 1e-4: [1.0, 0.0, 0.0]}, seconds=[0.1, 0.2, 0.3])
    res = summarise(Bench(), {"m": rec}, EvalConfig())
    m = res["methods"]["m"]
    assert m["auc@5"] == pytest.approx(100 * metrics.error_auc([1, 3, np.inf], [5])[5.0])
    assert {"auc@5", "auc@10", "auc@20"} <= set(m) and m["failed"] == 1
    assert m["precision@0.0005"] == pytest.approx(50.0)
    save_results(res, tmp_path)
    loaded = json.loads((tmp_path / "results.json").read_text())
    assert loaded["methods"]["m"]["per_pair"][2]["error"] is None  # failed pair: null, valid JSON


@pytest.mark.parametrize(
    "argv",
    [
        ["eval", "pose", "--benchmark", "synthetic", "--methods", "nosuch"],
        ["eval", "pose", "--benchmark", "megadepth-1500", "--methods", "sift"],  # no --data-root
        ["eval", "homography", "--benchmark", "hpatches", "--data-root", "/nonexistent", "--methods", "orb"],
        ["eval", "pose", "--benchmark", "synthetic", "--methods", "sift", "--max-pairs", "0"],
        ["eval", "pose", "--benchmark", "synthetic", "--methods", "loftr"],  # no --loftr-weights
    ],
)
def test_cli_bad_input_is_a_user_error_without_output(argv, tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(argv + ["--output", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_cli_eval_pose_synthetic_with_cache(tmp_path, capsys):
    cache, out = tmp_path / "cache", tmp_path / "out"
    argv = ["eval", "pose", "--benchmark", "synthetic", "--methods", "sift", "--max-pairs", "1", "--quiet",
            "--cache-dir", str(cache)]
    assert cli.main(argv + ["--output", str(out)]) == 0
    assert "AUC@5" in capsys.readouterr().out
    cached = sorted(cache.iterdir())
    assert len(cached) == 1 and cached[0].suffix == ".npz"
    first = json.loads((out / "results.json").read_text())
    assert {"auc@5", "auc@10", "auc@20", "precision@0.0005"} <= set(first["methods"]["sift"])
    assert cli.main(argv + ["--output", str(out)]) == 0  # second run reads the cached rendering
    second = json.loads((out / "results.json").read_text())
    errors = [r["methods"]["sift"]["per_pair"][0]["error"] for r in (first, second)]
    assert errors[0] == errors[1]


def test_bench_cost_arguments_are_forwarded():
    from affineformer.commands import bench

    args = cli.build_parser().parse_args(["bench", "cost", "--models", "affineformer-light", "--repeats", "2",
                                          "--no-memory"])
    assert args.func is bench.run
    assert bench.cost_argv(args) == ["--models", "affineformer-light", "--repeats", "2", "--no-memory"]
    assert bench.cost_argv(cli.build_parser().parse_args(["bench", "cost"])) == []


def test_homography_transfer_error_and_correct_count():
    from affineformer.geometry import homography_transfer_error

    H = np.array([[2.0, 0.0, 10.0], [0.0, 2.0, -4.0], [0.0, 0.0, 1.0]])
    k0 = np.array([[0.0, 0.0], [5.0, 5.0], [1.0, 2.0]])
    k1 = np.array([[10.0, -4.0], [20.0, 8.0], [12.0, 0.0]])  # exact, 2 px off, 0 px off... see below
    err = homography_transfer_error(H, k0, k1)
    assert np.allclose(err, [0.0, 2.0, 0.0])
    assert np.sum(err < 3.0) == 3 and homography_transfer_error(H, k0[:0], k1[:0]).shape == (0,)


def test_image_list_data_root_skips_masks(tmp_path):
    import cv2

    from affineformer.evaluation.synthetic import image_files

    (tmp_path / "p").mkdir()
    for name in ("a.jpg", "b.jpg", "b_mask.png"):
        cv2.imwrite(str(tmp_path / "p" / name), np.full((16, 16), 128, np.uint8))
    (tmp_path / "held.txt").write_text("p/b.jpg\np/b_mask.png\n")
    assert [f.name for f in image_files(tmp_path / "held.txt")] == ["b.jpg"]
    assert [f.name for f in image_files(tmp_path / "p")] == ["a.jpg", "b.jpg"]
    with pytest.raises(UserError):
        image_files(tmp_path / "missing.txt")


def test_cost_benchmark_runs_the_shipped_defaults_on_the_sample_pair(capsys):
    from affineformer import weights
    from affineformer.benchmarking import cost
    from affineformer.commands import bench

    args = cli.build_parser().parse_args(["bench", "cost", "--images", "sample"])
    assert bench.cost_argv(args) == ["--images", "sample"]
    # the import-free CLI offers exactly the input kinds make_batch knows
    assert dict(bench._COST_OPTIONS)["--images"]["choices"] == cost.IMAGES
    batch = cost.make_batch(96, 128, images="sample")
    assert batch["image0"].shape == (1, 1, 96, 128) and 0.0 <= float(batch["image1"].min())
    assert float(batch["image0"].std()) > 0.05  # real content, not a constant image
    model = cost.make_model("affineformer-light-shipped")
    shipped = weights.read_inference_defaults(weights.default_weights_path("light"))
    assert model.network.config.fine_iterations == shipped["fine_iterations"]
    assert model.network.config.match_threshold == shipped["match_threshold"]
    assert model.matcher.prewarp == shipped["prewarp"]  # the matcher layer's strategy is measured too
    assert cost.make_model("affineformer-light").config.fine_iterations == 1  # the paper's single pass
    assert cost.main(["--models", "affineformer-tiny", "--no-memory"]) == 2
    assert "unknown model 'affineformer-tiny'" in capsys.readouterr().err


def test_cli_eval_runs_both_shipped_variants_beside_a_candidate_file(tmp_path, capsys):
    """``affineformer-light`` and ``affineformer-full`` are the shipped files whatever ``--weights``
    names, ``affineformer`` is the ``--weights`` file: three matchers in one run, each with its own
    network, and the same file under two names gives the same figures."""
    from affineformer.methods import build_method
    from affineformer.weights import default_weights_path

    light = build_method("affineformer-light", weights="none", variant="full", device="cpu")
    assert (light.name, light.variant, light.weights) == ("affineformer-light", "light", "default")
    full = build_method("affineformer-full", weights="none", device="cpu")
    assert (full.name, full.variant, full.model.config.variant) == ("affineformer-full", "full", "full")
    out = tmp_path / "run"
    argv = ["eval", "homography", "--benchmark", "synthetic", "--max-pairs", "1", "--quiet",
            "--device", "cpu",
            "--methods", "affineformer,affineformer-light,affineformer-full",
            "--weights", str(default_weights_path("light")), "--output", str(out)]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "affineformer-full ran in" in text and "affineformer-light ran in" in text
    res = json.loads((out / "results.json").read_text())["methods"]
    assert set(res) == {"affineformer", "affineformer-light", "affineformer-full"}
    def figures(name):  # the pair's results without its wall time
        return {k: v for k, v in res[name]["per_pair"][0].items() if k != "seconds"}

    assert figures("affineformer") == figures("affineformer-light")
    assert all(figures(m)["num_matches"] > 100 for m in res)  # trained files: matches to compare
    assert figures("affineformer-full") != figures("affineformer-light")
