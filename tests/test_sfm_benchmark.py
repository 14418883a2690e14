"""The sfm benchmark (affineformer.evaluation.sfm): its ground truth agrees with what was rendered,
its pairwise metric has known answers, and COLMAP's SIFT pipeline reconstructs a rendered sequence."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from affineformer.cli import main
from affineformer.data.synthetic import cast_pixels, render_view
from affineformer.evaluation import sfm


def test_ground_truth_reprojects_the_rendered_points(tmp_path):
    """Points of the scene seen by frame 0 and by a later frame (exact ray casts), projected with the
    poses of gt.json, triangulate back onto themselves (< 1e-3 m) and reproject within 0.1 px; the
    saved frames are the renderings of those poses."""
    seq = sfm.render_sequence("street", tmp_path, n_frames=5, size=(96, 72))
    scene, atlas, K, T = sfm.sequence_setup("street", sfm.SFM_SEED, 5, (96, 72))
    np.testing.assert_allclose(seq.K, K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(seq.T_cw, T, rtol=0, atol=1e-12)
    img = cv2.imread(str(seq.frames / seq.names[3]), cv2.IMREAD_GRAYSCALE)
    again = render_view(scene, atlas, K, T[3], 96, 72)["image"]
    assert np.abs(img.astype(np.float64) - np.rint(again * 255)).max() <= 1
    ys, xs = np.mgrid[0:72:3, 0:96:3]
    px = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    hit = cast_pixels(scene, seq.K, seq.T_cw[0], px)
    ok = hit["depth"] > 0
    Xc = np.linalg.inv(seq.K) @ np.c_[px[ok], np.ones(ok.sum())].T * hit["depth"][ok]
    R0, t0 = seq.T_cw[0][:3, :3], seq.T_cw[0][:3, 3:]
    X = (R0.T @ (Xc - t0)).T
    Xh = np.c_[X, np.ones(len(X))].T
    for k in (2, 4):
        P0, Pk = seq.K @ seq.T_cw[0][:3], seq.K @ seq.T_cw[k][:3]
        uk = (Pk @ Xh)[:2] / (Pk @ Xh)[2]
        zk = (seq.T_cw[k][:3] @ Xh)[2]
        inside = (zk > 0) & (uk[0] > 0) & (uk[0] < 95) & (uk[1] > 0) & (uk[1] < 71)
        back = cast_pixels(scene, seq.K, seq.T_cw[k], uk[:, inside].T)
        seen = np.abs(back["depth"] - zk[inside]) < 1e-4 * zk[inside]
        assert seen.sum() > 50
        u0 = px[ok][inside][seen].T
        tri = cv2.triangulatePoints(P0, Pk, u0, uk[:, inside][:, seen])
        tri = (tri[:3] / tri[3]).T
        assert np.abs(tri - X[inside][seen]).max() < 1e-3 * np.abs(X).max()
        re = (Pk @ np.c_[tri, np.ones(len(tri))].T)
        assert np.abs(re[:2] / re[2] - uk[:, inside][:, seen]).max() < 0.1


def _similar_world(T_cw: np.ndarray, s: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The same cameras in the world ``X' = s R X + t``."""
    out = []
    for T in T_cw:
        Rc, C = T[:3, :3], -T[:3, :3].T @ T[:3, 3]
        Rn, Cn = Rc @ R.T, s * R @ C + t
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = Rn, -Rn @ Cn
        out.append(M)
    return np.stack(out)


def test_pairwise_errors_known_answers():
    """Zero error (AUC 100) for the true poses and for the same cameras in another gauge (scale,
    rotation, origin); a missing image fails its pairs; a rotated camera shows its rotation."""
    _, _, _, T = sfm.sequence_setup("room", sfm.SFM_SEED, 6, (64, 48))
    names = [f"{k:03d}.png" for k in range(6)]
    gt = dict(zip(names, T, strict=True))
    a = np.radians(30.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    moved = dict(zip(names, _similar_world(T, 2.5, R, np.array([3.0, -1.0, 7.0])), strict=True))
    for est in (gt, moved):
        rows = sfm.pairwise_errors(gt, est)
        assert len(rows) == 15 and max(r["error"] for r in rows) < 1e-4
        assert sfm.summarize(rows, 6, 6)["auc@5"] == pytest.approx(100.0, abs=0.01)
    del moved[names[2]]
    summary = sfm.summarize(sfm.pairwise_errors(gt, moved), 5, 6)
    assert summary["failed_pairs"] == 5 and summary["auc@20"] == pytest.approx(100.0 * 10 / 15, abs=0.01)
    turned = dict(gt)
    b = np.radians(2.0)
    Rz = np.array([[np.cos(b), -np.sin(b), 0], [np.sin(b), np.cos(b), 0], [0, 0, 1]])
    turned[names[5]] = np.block([[Rz, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]) @ gt[names[5]]
    rows = [r for r in sfm.pairwise_errors(gt, turned) if names[5] in r["pair"]]
    assert all(r["rot"] == pytest.approx(2.0, abs=1e-6) for r in rows)


def test_colmap_sift_reconstructs_a_rendered_sequence(tmp_path):
    """COLMAP's own SIFT pipeline (the baseline of the benchmark) on 12 rendered clutter frames, one
    thread: every frame registers and the poses are right to a few degrees."""
    seq = sfm.render_sequence("clutter", tmp_path / "cache", n_frames=12, size=(320, 240))
    poses, stats = sfm.run_colmap_sift(seq, tmp_path / "work", "sequential:5")
    summary = sfm.summarize(sfm.pairwise_errors(seq.poses(), poses), len(poses), 12)
    assert summary["registered"] == 12 and stats["points"] > 200
    assert all(stats[f"seconds_{k}"] > 0 for k in ("extraction", "matching", "mapping"))
    assert summary["median_rot"] < 2.0 and summary["auc@20"] > 50.0


def test_sift_pipeline_on_one_thread_is_repeatable(tmp_path):
    """docs/design.md "SfM benchmark": with every COLMAP stage on one thread, the SIFT pipeline twice
    on the same 8 frames gives the same poses to the last bit."""
    from affineformer.data.real.pseudo_gt import sift_reconstruction

    seq = sfm.render_sequence("room", tmp_path / "cache", n_frames=8, size=(256, 192))
    folders = [
        sift_reconstruction(seq.frames, tmp_path / run, list(seq.names), matching="sequential", overlap=3,
                            quadratic_overlap=False, num_threads=1)
        for run in ("a", "b")
    ]
    first, second = (sfm.reconstruction_poses(folder)[0] for folder in folders)
    assert len(first) >= 6 and first.keys() == second.keys()
    for name in first:
        np.testing.assert_array_equal(first[name], second[name])
    # a model already in memory reads as its folder does (scripts/probe_track_refinement.py)
    import pycolmap

    folder = folders[0]
    poses, stats = sfm.reconstruction_poses(pycolmap.Reconstruction(str(folder)))
    assert (poses.keys(), stats) == (first.keys(), sfm.reconstruction_poses(folder)[1])
    for name in first:
        np.testing.assert_array_equal(poses[name], first[name])


def test_eval_sfm_errors_are_one_line(tmp_path, capsys):
    assert main(["eval", "sfm", "--size", "64by48", "--cache-dir", str(tmp_path)]) == 2
    assert main(["eval", "sfm", "--methods", "sift", "--cache-dir", str(tmp_path)]) == 2
    assert main(["eval", "sfm", "--families", "forest", "--frames", "3", "--cache-dir", str(tmp_path)]) == 2
    assert main(["eval", "sfm", "--pairs", "sequential:x", "--methods", "colmap-sift", "--frames", "3",
                 "--size", "64x64", "--families", "room", "--cache-dir", str(tmp_path),
                 "--work-dir", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(line.startswith("error: ") for line in err)


def test_eval_command_defaults_match_the_benchmark():
    """The parser's copies of the benchmark's stream and families (kept there so that building the
    parser imports nothing heavy) are the benchmark's own."""
    from affineformer.commands import eval as eval_cmd

    assert eval_cmd.SFM_SEED == sfm.SFM_SEED
    assert eval_cmd.SFM_FAMILIES_DEFAULT == sfm.SFM_FAMILIES


def test_sfm_defaults_rule(load_script):
    """docs/design.md "SfM defaults": an accuracy candidate needs +1.0 pooled AUC@5; a speed candidate
    at most -0.5 and at least 10 % less time; runs that differ only after matching share the matches."""
    script = load_script("validate_sfm_defaults")
    base = {"auc@5": 50.0, "seconds": 200.0}
    assert script.verdict(base, {"auc@5": 51.0, "seconds": 400.0}, "accuracy")[0]
    assert not script.verdict(base, {"auc@5": 50.9, "seconds": 100.0}, "accuracy")[0]
    assert script.verdict(base, {"auc@5": 49.5, "seconds": 180.0}, "speed")[0]
    assert not script.verdict(base, {"auc@5": 49.4, "seconds": 100.0}, "speed")[0]
    assert not script.verdict(base, {"auc@5": 60.0, "seconds": 181.0}, "speed")[0]
    # "either" (round 6): as accurate, or as fast at the same AUC@5
    assert script.verdict(base, {"auc@5": 51.0, "seconds": 400.0}, "either")[0]
    assert script.verdict(base, {"auc@5": 49.5, "seconds": 180.0}, "either")[0]
    assert not script.verdict(base, {"auc@5": 50.5, "seconds": 190.0}, "either")[0]
    # "revert" (round 10): undoes a speed choice that cost at least 0.3 AUC@5, whatever the time
    assert script.verdict(base, {"auc@5": 50.3, "seconds": 400.0}, "revert")[0]
    assert not script.verdict(base, {"auc@5": 50.29, "seconds": 100.0}, "revert")[0]
    # "free" (round 12): +0.3 AUC@5 at most 5 % more time
    assert script.verdict(base, {"auc@5": 50.3, "seconds": 210.0}, "free")[0]
    assert not script.verdict(base, {"auc@5": 50.29, "seconds": 100.0}, "free")[0]
    assert not script.verdict(base, {"auc@5": 52.0, "seconds": 210.5}, "free")[0]
    # "deficit" (round 13): 100 - AUC@5 at least a fifth smaller, at most 10 % more time
    assert script.verdict(base, {"auc@5": 60.0, "seconds": 220.0}, "deficit")[0]  # 50 -> 40 left
    assert not script.verdict(base, {"auc@5": 59.9, "seconds": 100.0}, "deficit")[0]
    assert not script.verdict(base, {"auc@5": 70.0, "seconds": 220.5}, "deficit")[0]
    near = {"auc@5": 98.0, "seconds": 200.0}  # saturated: +0.4 is a fifth of what is left
    assert script.verdict(near, {"auc@5": 98.4, "seconds": 200.0}, "deficit")[0]
    assert not script.verdict(near, {"auc@5": 98.39, "seconds": 200.0}, "deficit")[0]
    # "deficit-accuracy" (round 14): the same share at any time cost
    assert script.verdict(near, {"auc@5": 98.4, "seconds": 900.0}, "deficit-accuracy")[0]
    assert not script.verdict(near, {"auc@5": 98.39, "seconds": 100.0}, "deficit-accuracy")[0]
    # rounds 11-13's candidates act on the final model alone: --from-final may run them, no others
    assert all(script.matching_options(opts, script.AFTER_REFINEMENT) == ()
               for r in (11, 12, 13) for opts, _ in script.ROUNDS[r].values())
    assert script.matching_options(["--extend-views", "0"], script.AFTER_REFINEMENT) != ()
    # round 23: the solver of the adjustments after the mapping and the final stages share one mapping
    # (--share-mapping); --ba-tolerance acts in the mapper too, so it does not
    post = ["--ba-gauge", "free", "--ba-strategy", "dogleg", "--extend-views", "2", "--refine-passes", "2",
            "--final-robust", "off", "--final-max-error", "0", "--final-passes", "1"]
    assert script.matching_options(post, script.AFTER_MAPPING) == ()
    assert all(script.matching_options(opts, script.AFTER_MAPPING) == ()
               for opts, _ in script.ROUNDS[23].values())
    assert script.matching_options(["--ba-tolerance", "0"], script.AFTER_MAPPING) == ("--ba-tolerance", "0")
    with pytest.raises(ValueError):
        script.verdict(base, base, "other")
    assert script.matching_options(shipped_flags := ["--weights", "default", "--coarse-tracks",
                                                     "--refine-tracks", "2"]) == tuple(shipped_flags[:2])
    shipped = ["--weights", "default"]
    after = ["--refine-tracks", "1", "--min-confidence", "0.8"]
    assert script.matching_options(shipped + after) == tuple(shipped)
    assert script.matching_options(shipped + ["--prewarp", "none"]) == (*shipped, "--prewarp", "none")
    # the options that key reconstruct's match cache are the only ones that are not after matching
    from affineformer.cli import build_parser
    from affineformer.commands.reconstruct import MATCHING_OPTIONS, matcher_settings

    args = build_parser().parse_args(["reconstruct", "images", "out"])
    assert set(json.loads(matcher_settings(args))) == set(MATCHING_OPTIONS)
    assert {"--extend-views", "--refine-passes", "--global-ba-growth", "--quantum", "--min-confidence",
            "--device", "--no-extend-tracks"} <= script.AFTER_MATCHING
    assert not {"--weights", "--threshold", "--prewarp", "--precision", "--max-size", "--backend",
                "--variant", "--min-verified"} & script.AFTER_MATCHING
    both = script.combine(["refine-tracks-1", "prewarp-none"], script.ROUNDS[1])
    assert both == ["--refine-tracks", "1", "--prewarp", "none"]
    # round 2: candidates that set a common option conflict, the higher pooled AUC@5 is kept
    cands = script.ROUNDS[2]
    summary = {"refine-tracks-1": {"auc@5": 60.0}, "quantum-8-refine": {"auc@5": 62.0},
               "prewarp-none": {"auc@5": 55.0}}
    adopted = script.combine(["refine-tracks-1", "quantum-8-refine", "prewarp-none"], cands, summary)
    assert adopted == ["--quantum", "8", "--refine-tracks", "1", "--prewarp", "none"]
    summary["refine-tracks-1"]["auc@5"] = 63.0
    adopted = script.combine(["refine-tracks-1", "quantum-8-refine"], cands, summary)
    assert adopted == ["--refine-tracks", "1"]


def test_match_errors_of_a_cache_against_the_scene(load_script, tmp_path, capsys):
    """scripts/sequence_match_errors.py --matches: cached matches moved by a known 0.5 px (x) off the
    rendered scene's exact correspondences read back as a median error of 0.5 px, all within 1 px, and
    a mean error vector of (+0.5, 0)."""
    from affineformer.data.synthetic import transfer_pixels

    script = load_script("sequence_match_errors")
    seq = sfm.render_sequence("room", tmp_path / "cache", seed=777, n_frames=3, size=(160, 120))
    scene, _, K, T = sfm.sequence_setup("room", 777, 3, (160, 120))
    ys, xs = np.mgrid[20:100:10, 20:140:10]
    kp0 = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64) + 0.25
    (tmp_path / "run" / "matches").mkdir(parents=True)
    for i, j in ((0, 1), (1, 2)):
        on, truth, _ = transfer_pixels(scene, K, T[i], T[j], kp0)
        kp1 = truth[on] + [0.5, 0.0]
        np.savez(tmp_path / "run" / "matches" / f"{i}{j}.npz", name0=seq.names[i], name1=seq.names[j],
                 settings="x", keypoints0=kp0[on].astype(np.float32), keypoints1=kp1.astype(np.float32),
                 confidence=np.ones(on.sum(), np.float32))
    argv = ["--family", "room", "--seed", "777", "--n-frames", "3", "--size", "160x120", "--cache-dir",
            str(tmp_path / "cache"), "--matches", str(tmp_path / "run"), "--upto", "3"]
    assert script.main(argv) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert "median error 0.50" in line and "within 1 px 1.000" in line
    assert "mean error vector (within 2 px) +0.500 +0.000" in line or "+0.500 -0.000" in line


def test_runs_on_disjoint_sequences_pool_into_one_result(tmp_path, capsys):
    """``eval sfm --pool``: two runs of COLMAP's SIFT pipeline, one sequence each, pool into the result
    of both sequences, its overall recomputed from every pair (checked against the errors of the two
    models read back from their folders); a sequence in two runs, a run of another stream or a
    missing file gives one line."""

    seqs = [sfm.render_sequence(f, tmp_path / "cache", n_frames=8, size=(256, 192))
            for f in ("room", "clutter")]
    dirs = []
    for seq in seqs:
        res = sfm.evaluate_sfm([seq], ("colmap-sift",), tmp_path / seq.name / "work", "sequential:3")
        res["seed"] = sfm.SFM_SEED
        (tmp_path / seq.name / "results.json").write_text(json.dumps(res, default=float))
        dirs.append(str(tmp_path / seq.name))
    assert main(["eval", "sfm", "--pool", ",".join(dirs), "--output", str(tmp_path / "all")]) == 0
    assert "overall" in capsys.readouterr().out
    pooled = json.loads((tmp_path / "all" / "results.json").read_text())["methods"]["colmap-sift"]
    assert list(pooled["sequences"]) == ["room", "clutter"]
    rows, registered = [], 0
    for seq in seqs:
        models = (tmp_path / seq.name / "work" / seq.folder.name / "colmap-sift" / "sparse").iterdir()
        poses = max((sfm.reconstruction_poses(m)[0] for m in models), key=len)  # the largest, as the run
        rows += sfm.pairwise_errors(seq.poses(), poses)
        registered += len(poses)
    expected = sfm.summarize(rows, registered, 16)
    assert registered >= 12 and len(rows) == 2 * 28
    for key, value in expected.items():
        assert pooled["overall"][key] == pytest.approx(value, rel=1e-12), key
    assert pooled["overall"]["points"] == sum(pooled["sequences"][s]["points"] for s in ("room", "clutter"))

    other = json.loads((tmp_path / "room" / "results.json").read_text())
    other["seed"] = 7
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "results.json").write_text(json.dumps(other))
    assert main(["eval", "sfm", "--pool", f"{dirs[0]},{dirs[0]}"]) == 2
    assert main(["eval", "sfm", "--pool", f"{dirs[1]},{tmp_path / 'other'}"]) == 2
    assert main(["eval", "sfm", "--pool", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("error: ") for line in err)


def test_mapping_probe_reads_the_stages_off_colmaps_log(load_script):
    """scripts/probe_mapping.py: the initial pair's search runs from its first "Finding" line to the
    registration of the pair, each global adjustment from its line to the next one; bad settings are
    refused."""
    probe = load_script("probe_mapping")
    lines = [
        "I20261224 10:00:00.000000 1 incremental_pipeline.cc:465] Finding good initial image pair",
        "I20261224 10:00:02.500000 1 incremental_pipeline.cc:429] => Relaxing the constraints.",
        "I20261224 10:00:02.600000 1 incremental_pipeline.cc:465] Finding good initial image pair",
        "I20261224 10:00:05.000000 1 incremental_pipeline.cc:492] Registering initial image pair #7 and #3",
        "I20261224 10:00:05.100000 1 incremental_pipeline.cc:510] Global bundle adjustment",
        "I20261224 10:00:06.100000 1 incremental_pipeline.cc:620] Registering image #4 (num_reg_frames=2)",
        "not a log line",
        "I20261224 10:00:07.000000 1 pipeline.cc:88] Retriangulation and Global bundle adjustment",
        "I20261224 10:00:10.000000 1 incremental_pipeline.cc:826] Keeping successful reconstruction",
    ]
    got = probe.log_seconds(lines)
    assert got["init_search"] == pytest.approx(5.0) and got["total"] == pytest.approx(10.0)
    assert got["global_ba"] == pytest.approx(1.0 + 3.0) and got["global_ba_count"] == 2
    assert probe.parse_variant("a:init_angle=4,local_refinements=1") == (
        "a", {"init_angle": 4.0, "local_refinements": 1.0})
    assert probe.parse_variant("plain") == ("plain", {})
    with pytest.raises(SystemExit):
        probe.parse_variant("b:angle=4")
