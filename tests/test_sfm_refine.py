"""Multi-view keypoint refinement (affineformer.sfm.refine): the network's refiner moves perturbed
keypoints of a rendered scene back onto the reference's point, and a refined reconstruction keeps its
cameras."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from affineformer import Matcher
from affineformer.data.synthetic import cast_pixels, render_view, transfer_pixels
from affineformer.evaluation import sfm
from affineformer.sfm.refine import fine_map, refine_to_reference


def test_refiner_moves_perturbed_keypoints_back_to_the_reference_point():
    """Frames 0 and 1 of a rendered street sequence (320x240, exact geometry): points of frame 0 that
    frame 1 sees, their true pixels in frame 1 moved by up to 1.5 px; the shipped refiner (fp32, four
    passes) brings the median error from 1.2 px to under 0.3 px."""
    w, h = 320, 240
    scene, atlas, K, T = sfm.sequence_setup("street", sfm.SFM_SEED, 9, (w, h))
    img0, img1 = (render_view(scene, atlas, K, T[k], w, h)["image"] for k in (0, 1))
    ys, xs = np.mgrid[8:h - 8:6, 8:w - 8:6]
    px = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    ok, u1, z1 = transfer_pixels(scene, K, T[0], T[1], px)
    u1, z1 = u1[ok], z1[ok]
    inside = (z1 > 0) & (u1[:, 0] > 8) & (u1[:, 0] < w - 8) & (u1[:, 1] > 8) & (u1[:, 1] < h - 8)
    back = cast_pixels(scene, K, T[1], u1[inside])
    seen = np.abs(back["depth"] - z1[inside]) < 1e-4 * z1[inside]
    src, truth = px[ok][inside][seen], u1[inside][seen]
    assert len(truth) > 500
    start = truth + np.random.default_rng(0).uniform(-1.5, 1.5, truth.shape)
    m = Matcher("light", device="cpu", precision="fp32")
    with torch.inference_mode():
        f0, f1 = (fine_map(m.model, im, m.device, "fp32") for im in (img0, img1))
        moved = refine_to_reference(m.model, f0, f1, src, start).numpy()
    before = np.median(np.linalg.norm(start - truth, axis=1))
    after = np.median(np.linalg.norm(moved - truth, axis=1))
    assert before > 1.0 and after < 0.3
    # passes: the model's number is the default; one pass moves part of the way
    n = m.model.config.fine_iterations
    with torch.inference_mode():
        same = refine_to_reference(m.model, f0, f1, src, start, iterations=n).numpy()
        once = refine_to_reference(m.model, f0, f1, src, start, iterations=1).numpy()
    assert n > 1 and np.array_equal(same, moved)
    assert after < np.median(np.linalg.norm(once - truth, axis=1)) < before


def test_reconstruct_with_track_refinement(tmp_path, capsys):
    """``reconstruct --refine-tracks 1`` on 6 small rendered frames: the refinement moves most
    non-reference observations, bundle adjustment keeps every camera the mapping registered (6 here),
    and the benchmark reads the refined model (its poses against the ground truth)."""
    # 256x192: at 192x144 the mapping registered 5 of 6 with bf16 matches and 2 of 6 with fp32 ones.
    # fp32 pinned: bf16 matches differ with the CPU's kernels (AMX, AVX512-BF16); with those of an AMD
    # Zen 4 (AVX512-BF16, no AMX) the mapping registered only 4 of 6 here
    seq = sfm.render_sequence("room", tmp_path / "cache", n_frames=6, size=(256, 192))
    # every match and COLMAP's 4 px bounds (reconstruct's 0.8 floor and 1 px bound, chosen at 640x480,
    # leave too few on frames this small to register 5: 3 of 6 at 1 px); every cell, whatever the default
    options = ["--refine-tracks", "1", "--min-confidence", "0", "--max-error", "4", "--keypoint-stride", "1",
               "--precision", "fp32"]
    poses, stats = sfm.run_affineformer(seq, tmp_path / "work", "sequential:2", options)
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.startswith("refined "))
    moved, total = (int(v) for v in line.split()[1:4:2])
    assert moved > 0.5 * total > 0
    mapped = next(ln for ln in out.splitlines() if ln.startswith("registered "))  # "registered 5/6 images"
    registered = int(mapped.split()[1].split("/")[0])
    assert len(poses) == registered >= 5 and stats["points"] > 100  # every camera of the mapping kept
    errors = [r["rot"] for r in sfm.pairwise_errors(seq.poses(), poses) if np.isfinite(r["rot"])]
    assert np.median(errors) < 3.0
    # every stage of the run has its seconds, in timings.json and in the benchmark's statistics
    stages = ("matching", "merge", "database", "verification", "mapping", "refinement")
    timings = json.loads((tmp_path / "work" / "timings.json").read_text())
    # plus the global-mapper retry when the incremental mapping registered too few of the six frames
    # (reconstruct's --retry-partial; with the stage-17 light file it maps fewer here and the retry
    # registers the rest, which the asserts above check)
    assert set(stages) <= set(timings) <= set(stages) | {"mapping_global_retry"}
    assert all(v >= 0 for v in timings.values())
    assert timings["matching"] > 0 and timings["mapping"] > 0
    assert {f"seconds_{k}" for k in stages} <= set(stats)
    assert "pairs/s" in next(ln for ln in out.splitlines() if ln.startswith("matched "))


def test_shared_mapping_refines_to_the_full_runs_model(load_script, tmp_path, capfd):
    """scripts/validate_sfm_defaults.py --share-mapping: refining a copy of the unrefined model of a
    ``--refine-tracks 0`` run gives the model of the full ``reconstruct`` run (same poses, points and
    observations; COLMAP maps on one thread), its seconds are the mapping run's plus the refinement's,
    and ``--pool`` reads the saved results back as the run's own summary; with ``--quiet`` nothing of
    COLMAP's bundle adjustment reports is printed. ``--from-final`` (:func:`final_variant`): the
    defaults' final stages applied to a run made without them (``FINAL_OFF``) give the full run's
    cameras and points."""
    script = load_script("validate_sfm_defaults")
    seq = sfm.render_sequence("room", tmp_path / "cache", n_frames=6, size=(256, 192))
    # the small frames' options of test_reconstruct_with_track_refinement, with the extension limited
    options = ["--min-confidence", "0", "--max-error", "4", "--keypoint-stride", "1", "--precision", "fp32",
               "--extend-views", "2"]
    run = script.mapping_run(options)
    assert run == [*options[:8], "--refine-tracks", "0"]
    match_dirs: dict = {}
    full = script.run_variant(seq, tmp_path / "full", options, match_dirs, pairs="sequential:2")
    mapped = (tmp_path / "mapped", *script.run_variant(seq, tmp_path / "mapped", run, match_dirs,
                                                       pairs="sequential:2")[1:])
    assert "seconds_refinement" not in mapped[1] and mapped[1]["seconds_mapping"] > 0
    shared = script.refine_variant(seq, mapped, tmp_path / "shared", options, pairs="sequential:2")
    out, err = capfd.readouterr()
    assert "observations added by track extension" in out
    assert "Bundle adjustment report" not in out + err  # --quiet: COLMAP's reports too
    assert len(full[0]) >= 5 and set(shared[0]) == set(full[0])
    for name, T in full[0].items():
        np.testing.assert_allclose(shared[0][name], T, atol=1e-9)
    for key in ("points", "track_length", "reprojection_error"):
        assert shared[1][key] == pytest.approx(full[1][key], abs=1e-9)
    refined = shared[1]["seconds_refinement"]
    assert refined > 0 and shared[2] == pytest.approx(mapped[2] + refined)
    # --from-final: the defaults' final stages (round 16) applied to a copy of a run made without them
    # (FINAL_OFF) give the full run's model, and that run's own model differs
    off = script.run_variant(seq, tmp_path / "off", [*options, *script.FINAL_OFF], match_dirs,
                             pairs="sequential:2")
    assert off[1]["reprojection_error"] > full[1]["reprojection_error"] + 0.05  # the filter's effect
    final = script.final_variant(seq, tmp_path / "off", tmp_path / "final", [], pairs="sequential:2")
    assert set(final[0]) == set(full[0])
    for name, T in full[0].items():
        np.testing.assert_allclose(final[0][name], T, atol=1e-9)
    assert final[1]["points"] == full[1]["points"]
    stages = json.loads((tmp_path / "off" / "timings.json").read_text())  # the source's own seconds
    assert final[1]["seconds_final_filter"] > 0
    assert final[2] == pytest.approx(sum(stages.values()) + final[1]["seconds_final_filter"])
    # the results as saved for --pool, read back by name
    for name, result in (("defaults", full), ("a", shared)):
        (tmp_path / "pool" / "room" / name).mkdir(parents=True)
        script.save_result(tmp_path / "pool" / "room" / name, result)
    seq = dataclasses.replace(seq, name="room")
    summary, done = script.pooled_runs([tmp_path / "pool"], [seq], {"a": (options, "speed")})
    own = script.pooled([seq], {"room": shared})
    assert done == [seq] and summary["a"]["auc@5"] == pytest.approx(own["auc@5"])
    assert summary["defaults"]["seconds"] == pytest.approx(full[2])


def test_coarse_lattice_is_where_the_matcher_puts_first_image_keypoints():
    """The first image's keypoints are its coarse cell centres, also when the matcher downscales."""
    from affineformer.sfm.merge import coarse_lattice, snap_to_lattice

    scene, atlas, K, T = sfm.sequence_setup("room", sfm.SFM_SEED, 3, (240, 180))
    img0, img1 = (render_view(scene, atlas, K, T[k], 240, 180)["image"] for k in (0, 1))
    m = Matcher("light", device="cpu", precision="fp32", max_size=200, threshold=0.0, min_verified=0)
    a, b = m.load(img0), m.load(img1)
    assert a.scale != (1.0, 1.0)
    res = m.match(a, b)
    assert len(res.keypoints0) > 100
    origin, step = coarse_lattice(a.scale)
    np.testing.assert_allclose(step, 8 * np.asarray(a.scale))
    np.testing.assert_allclose(snap_to_lattice(res.keypoints0, origin, step), res.keypoints0, atol=1e-3)
    moved = snap_to_lattice(res.keypoints1, *coarse_lattice(b.scale))
    assert np.abs(moved - res.keypoints1).max() <= np.hypot(*step) / 2 + 1e-3  # at most half a diagonal


def test_reconstruct_with_coarse_tracks(tmp_path, capsys):
    """``reconstruct --coarse-tracks`` on the 6 small frames of the test above: the same matches give
    longer tracks than the 1 px merge (every image's keypoints are its cell centres in all pairs), the
    mapping runs at half a cell's diagonal, the refinement moves the observations and keeps the cameras.
    The track extension is off in both runs: it adds observations to either merge's tracks, and the
    lengths compared here are the merge's."""
    seq = sfm.render_sequence("room", tmp_path / "cache", n_frames=6, size=(192, 144))
    options = ["--refine-tracks", "1", "--min-confidence", "0", "--max-error", "4", "--keypoint-stride", "1",
               "--no-extend-tracks"]
    fine, fine_stats = sfm.run_affineformer(seq, tmp_path / "fine", "sequential:2", options)
    fine_out = capsys.readouterr().out
    shutil.copytree(tmp_path / "fine" / "matches", tmp_path / "coarse" / "matches")  # the same matches
    work = tmp_path / "coarse"
    coarse, stats = sfm.run_affineformer(seq, work, "sequential:2", [*options, "--coarse-tracks"])
    out = capsys.readouterr().out
    assert "matched 0 pair(s)" in out  # the same matches
    assert "coarse tracks: mapping at 5.66 px" in out

    def keypoints(text: str) -> int:
        return int(next(ln for ln in text.splitlines() if "merged keypoints" in ln).split()[2])

    assert keypoints(out) < 0.8 * keypoints(fine_out)  # cell centres shared across pairs
    line = next(ln for ln in out.splitlines() if ln.startswith("refined "))
    moved, total = (int(v) for v in line.split()[1:4:2])
    assert moved > 0.5 * total > 0
    assert len(coarse) >= 5 and stats["reprojection_error"] < 4.0
    assert stats["track_length"] > fine_stats["track_length"]
    errors = [r["rot"] for r in sfm.pairwise_errors(seq.poses(), coarse) if np.isfinite(r["rot"])]
    assert np.median(errors) < 3.0


def test_track_extension_adds_true_observations(tmp_path, capsys, monkeypatch):
    """``extend_tracks`` on a refined model of 8 small rendered frames matched ``sequential:2``: it adds
    observations in views the tracks never matched, the tracks get longer, and the added observations
    lie where the rendered scene puts the reference observation's point as closely as the matched
    ones do (median 0.46 px for both at this size; visibility checked by casting back). With room
    for only two fine maps at a time (maps recomputed) the model comes out the same."""
    import pycolmap

    from affineformer.sfm import refine
    from affineformer.sfm.refine import refine_reconstruction, track_table

    size = (192, 144)
    seq = sfm.render_sequence("room", tmp_path / "cache", n_frames=8, size=size)
    # the model as the refinement leaves it: without the final stages (round 16), whose 0.3 px filter
    # would leave only the most accurate matched observations to compare the added ones with
    options = ["--min-confidence", "0", "--max-error", "4", "--keypoint-stride", "1", "--final-robust", "off",
               "--final-max-error", "0"]
    sfm.run_affineformer(seq, tmp_path / "work", "sequential:2", options)
    capsys.readouterr()
    rec = pycolmap.Reconstruction(str(tmp_path / "work" / "sparse" / "0"))
    counts = {iid: len(rec.images[iid].points2D) for iid in rec.reg_image_ids()}
    length = rec.compute_mean_track_length()
    stats = refine_reconstruction(rec, Matcher("light", device="cpu"), seq.frames, max_error=1.0, extend=True)
    assert stats.added > 100 and rec.compute_mean_track_length() > length + 0.3
    monkeypatch.setattr(refine, "MAX_MAPS", 2)
    few = pycolmap.Reconstruction(str(tmp_path / "work" / "sparse" / "0"))
    again = refine_reconstruction(few, Matcher("light", device="cpu"), seq.frames, max_error=1.0, extend=True)
    assert again.added == stats.added and few.num_points3D() == rec.num_points3D()
    for iid in rec.reg_image_ids():
        xy = np.array([p.xy for p in rec.images[iid].points2D])
        assert np.allclose(np.array([p.xy for p in few.images[iid].points2D]), xy, atol=1e-6)
    # one view per track at most, the farthest: fewer added, no track gains two
    one = pycolmap.Reconstruction(str(tmp_path / "work" / "sparse" / "0"))
    before = {pid: len(p.track.elements) for pid, p in one.points3D.items()}
    stats1 = refine_reconstruction(one, Matcher("light", device="cpu"), seq.frames, max_error=1.0,
                                   extend=True, extend_views=1)
    assert 0 < stats1.added < stats.added
    grown = [len(p.track.elements) - before[pid] for pid, p in one.points3D.items() if pid in before]
    assert max(grown) <= 1
    # one refiner pass per observation (--refine-passes 1): other positions, still observations added
    fast = pycolmap.Reconstruction(str(tmp_path / "work" / "sparse" / "0"))
    stats_fast = refine_reconstruction(fast, Matcher("light", device="cpu"), seq.frames, max_error=1.0,
                                       extend=True, passes=1)
    assert stats_fast.added > 0.5 * stats.added
    iid = next(iter(rec.reg_image_ids()))
    k = counts[iid]
    assert not np.allclose(np.array([p.xy for p in fast.images[iid].points2D][:k]),
                           np.array([p.xy for p in rec.images[iid].points2D][:k]), atol=1e-3)

    scene, _, K, T = sfm.sequence_setup("room", sfm.SFM_SEED, 8, size)
    frame = {rec.images[iid].name: k for iid in rec.reg_image_ids() for k, n in enumerate(seq.names)
             if n == rec.images[iid].name}
    errors: dict[bool, list[float]] = {True: [], False: []}  # added, matched
    for t in track_table(rec).values():
        ref_iid, ref_idx = t[0]
        if ref_idx >= counts[ref_iid]:
            continue
        ref_xy = np.asarray(rec.images[ref_iid].points2D[ref_idx].xy) - 0.5  # COLMAP -> our pixels
        for iid, idx in t[1:]:
            a, b = frame[rec.images[ref_iid].name], frame[rec.images[iid].name]
            on, uv, z = transfer_pixels(scene, K, T[a], T[b], ref_xy[None])
            back = cast_pixels(scene, K, T[b], uv)["depth"]
            if on[0] and abs(back[0] - z[0]) < 1e-3 * z[0]:  # visible in the target
                xy = np.asarray(rec.images[iid].points2D[idx].xy) - 0.5
                errors[idx >= counts[iid]].append(float(np.linalg.norm(xy - uv[0])))
    assert len(errors[True]) > 50
    added, matched = (np.median(errors[k]) for k in (True, False))
    assert added < 0.75 and added < 1.25 * matched  # as accurate as the matched, refined observations
