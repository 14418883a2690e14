"""SfM tooling: pairs, sharding, keypoint merging, COLMAP database, mapping on a rendered box scene."""

from __future__ import annotations

import os
from pathlib import Path

import cv2  # noqa: F401  (imported before pycolmap, see affineformer.sfm.database.import_pycolmap)
import numpy as np
import pytest

from affineformer.errors import UserError
from affineformer.sfm import PairMatches, make_pairs, merge_matches, parse_shard, shard_pairs
from affineformer.sfm.database import (
    COLMAP_OFFSET,
    import_pycolmap,
    run_mapping,
    verify_matches,
    write_database,
)
from affineformer.sfm.merge import coarse_lattice, one_to_one, quantize_keypoints, stride_subsample
from affineformer.sfm.pipeline import cache_path, load_all, match_pairs, reconstruct_from_cache

# ----------------------------------------------------------------------------------------------
# A tiny renderer: a textured box seen by pinhole cameras (convex, so no face hides another).

W, H = 320, 240
FOCAL = 1.2 * max(W, H)  # COLMAP's prior for images without EXIF, so the prior is right
K = np.array([[FOCAL, 0, (W - 1) / 2], [0, FOCAL, (H - 1) / 2], [0, 0, 1]])


def texture(size: int, seed: int) -> np.ndarray:
    """Multi-scale random texture, uint8 (size, size)."""
    rng = np.random.default_rng(seed)
    img = np.zeros((size, size), np.float32)
    for cells in (4, 8, 16, 32, 64):
        img += (
            cv2.resize(rng.random((cells, cells)).astype(np.float32), (size, size), cv2.INTER_CUBIC)
            / cells**0.3
        )
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


def box_faces(half: float = 1.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(corners (4, 3) in order [o, o+u, o+u+v, o+v], outward normal) of the +x, +y and +z faces."""
    h = half
    return [
        (np.array([[h, -h, -h], [h, h, -h], [h, h, h], [h, -h, h]]), np.array([1.0, 0, 0])),
        (np.array([[h, h, -h], [-h, h, -h], [-h, h, h], [h, h, h]]), np.array([0, 1.0, 0])),
        (np.array([[-h, -h, h], [h, -h, h], [h, h, h], [-h, h, h]]), np.array([0, 0, 1.0])),
    ]


def look_at(center: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R, t) of a camera at ``center`` looking at the origin, world z up."""
    z = -center.astype(np.float64)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ center


def project(R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    x = (K @ (R @ X.T + t[:, None])).T
    return x[:, :2] / x[:, 2:]


def camera_centers(n: int, azimuths: tuple[float, float] = (25.0, 65.0)) -> np.ndarray:
    """``n`` centres on a circle of radius 6 at height 3.5, azimuths (degrees) evenly from first to last."""
    az = np.deg2rad(np.linspace(*azimuths, n))
    return np.stack([6 * np.cos(az), 6 * np.sin(az), np.full(n, 3.5)], axis=1)


def render_scene(folder, n_views: int = 4, tex: int = 256, azimuths: tuple[float, float] = (25.0, 65.0)):
    """Write ``view{i}.png``; return (names, cameras [(R, t)], faces). Centres: :func:`camera_centers`."""
    faces = box_faces()
    textures = [texture(tex, 10 + k) for k in range(len(faces))]
    src = np.array([[-0.5, -0.5], [tex - 0.5, -0.5], [tex - 0.5, tex - 0.5], [-0.5, tex - 0.5]], np.float32)
    names, cams = [], []
    for i, c in enumerate(camera_centers(n_views, azimuths)):
        R, t = look_at(c)
        img = np.full((H, W), 40, np.uint8)
        for (corners, _), texture_img in zip(faces, textures, strict=True):
            dst = project(R, t, corners).astype(np.float32)
            Hm = cv2.getPerspectiveTransform(src, dst)
            warped = cv2.warpPerspective(texture_img, Hm, (W, H), flags=cv2.INTER_LINEAR)
            mask = cv2.warpPerspective(np.ones_like(texture_img), Hm, (W, H), flags=cv2.INTER_NEAREST)
            img[mask > 0] = warped[mask > 0]
        name = f"view{i}.png"
        cv2.imwrite(str(folder / name), img)
        names.append(name)
        cams.append((R, t))
    return names, cams, faces


def ground_truth_matches(cams, faces, i: int, j: int, per_side: int = 24, seed: int = 0):
    """Exact projections of points on the box faces visible (front-facing) in views i and j."""
    rng = np.random.default_rng(seed + 100 * i + j)
    kp0, kp1 = [], []
    a, b = np.meshgrid(np.linspace(0.03, 0.97, per_side), np.linspace(0.03, 0.97, per_side))
    for corners, normal in faces:
        o, u, v = corners[0], corners[1] - corners[0], corners[3] - corners[0]
        X = o + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
        ok = np.ones(len(X), bool)
        for R, t in (cams[i], cams[j]):
            center = -R.T @ t
            ok &= (center - o) @ normal > 0
        if ok.any():
            kp0.append(project(*cams[i], X[ok]))
            kp1.append(project(*cams[j], X[ok]))
    kp0, kp1 = np.concatenate(kp0), np.concatenate(kp1)
    noise = rng.normal(0, 0.15, size=(2, *kp0.shape))
    return (kp0 + noise[0]).astype(np.float32), (kp1 + noise[1]).astype(np.float32)


def box_with_matches(tmp_path, azimuths: tuple[float, float] = (25.0, 65.0)):
    """Four box views (:func:`render_scene`) in ``tmp_path/images`` and the exact matches of every pair:
    (images folder, names, cameras, ``gt(name0, name1) -> (kp0, kp1, confidence)``)."""
    images = tmp_path / "images"
    images.mkdir()
    names, cams, faces = render_scene(images, n_views=4, azimuths=azimuths)
    truth = {(names[i], names[j]): ground_truth_matches(cams, faces, i, j)
             for i in range(4) for j in range(i + 1, 4)}

    def gt(a, b):
        kp0, kp1 = truth[(a, b)]
        return kp0, kp1, np.ones(len(kp0), np.float32)

    return images, names, cams, gt


# ----------------------------------------------------------------------------------------------
# Pairs and shards


def test_pairs_exhaustive_sequential_and_file(tmp_path):
    names = ["a", "b", "c", "d"]
    assert make_pairs(names, "exhaustive") == [
        ("a", "b"),
        ("a", "c"),
        ("a", "d"),
        ("b", "c"),
        ("b", "d"),
        ("c", "d"),
    ]
    assert make_pairs(names, "sequential:1") == [("a", "b"), ("b", "c"), ("c", "d")]
    assert make_pairs(names, "sequential:2") == [("a", "b"), ("a", "c"), ("b", "c"), ("b", "d"), ("c", "d")]
    assert len(make_pairs([str(k) for k in range(10)], "sequential")) == 5 + 5 + 5 + 5 + 5 + 4 + 3 + 2 + 1
    f = tmp_path / "pairs.txt"
    f.write_text("# comment\na c\nc a\nb d  # reversed duplicates dropped\n\n")
    assert make_pairs(names, str(f)) == [("a", "c"), ("b", "d")]
    f.write_text("a zz\n")
    with pytest.raises(UserError, match="zz"):
        make_pairs(names, str(f))
    with pytest.raises(UserError, match="unknown --pairs"):
        make_pairs(names, "retrieval")


def test_shards_partition_pairs():
    pairs = make_pairs([str(k) for k in range(7)], "exhaustive")
    shards = [shard_pairs(pairs, i, 3) for i in range(3)]
    assert sorted(p for s in shards for p in s) == sorted(pairs)
    assert sum(len(s) for s in shards) == len(pairs) == 21
    assert shards[1][:2] == [pairs[1], pairs[4]]
    assert parse_shard("2/5") == (2, 5)
    for bad in ("5/5", "1-2", "a/b", "0/0"):
        with pytest.raises(UserError):
            parse_shard(bad)


# ----------------------------------------------------------------------------------------------
# Merging


def test_quantize_groups_and_averages():
    pts = np.array([[10.2, 5.1], [9.8, 4.9], [3.0, 7.0], [10.6, 5.0]])
    merged, index = quantize_keypoints(pts, 1.0)
    # (10.2, 5.1) and (9.8, 4.9) round to (10, 5); (10.6, 5.0) rounds to (11, 5); sorted by (y, x).
    np.testing.assert_allclose(merged, [[10.0, 5.0], [10.6, 5.0], [3.0, 7.0]], atol=1e-6)
    np.testing.assert_array_equal(index, [0, 0, 2, 1])
    merged4, index4 = quantize_keypoints(pts, 8.0)  # coarser: (10.6, 5) joins the (10, 5) group
    assert len(merged4) == 2 and index4[0] == index4[1] == index4[3]


def test_one_to_one_keeps_most_confident():
    idx0 = np.array([0, 0, 1, 2, 3])
    idx1 = np.array([5, 6, 6, 7, 7])
    conf = np.array([0.5, 0.9, 0.8, 0.3, 0.4])
    # 0->6 (0.9) beats 0->5; then 1->6 loses to 0->6; 3->7 (0.4) beats 2->7.
    np.testing.assert_array_equal(one_to_one(idx0, idx1, conf), [1, 4])


def test_merge_builds_shared_tracks():
    # image "b" sees the same spot (20, 30) in both pairs, up to 0.3 px: it must become one keypoint.
    ab = PairMatches(
        "a",
        "b",
        np.array([[1.0, 1.0], [5.0, 5.0]]),
        np.array([[20.1, 30.2], [40.0, 40.0]]),
        np.array([0.9, 0.8]),
    )
    bc = PairMatches(
        "b",
        "c",
        np.array([[19.8, 29.9], [60.0, 10.0]]),
        np.array([[7.0, 7.0], [8.0, 8.0]]),
        np.array([0.7, 0.6]),
    )
    merged = merge_matches([ab, bc])
    assert sorted(merged.keypoints) == ["a", "b", "c"]
    kb = merged.keypoints["b"]
    assert len(kb) == 3  # (20, 30) merged, (40, 40), (60, 10)
    i_ab = merged.matches[("a", "b")][0, 1]
    i_bc = merged.matches[("b", "c")][0, 0]
    assert i_ab == i_bc
    np.testing.assert_allclose(kb[i_ab], [19.95, 30.05], atol=1e-5)
    for (n0, n1), m in merged.matches.items():
        assert m.max(0)[0] < len(merged.keypoints[n0]) and m.max(0)[1] < len(merged.keypoints[n1])
    np.testing.assert_allclose(merged.scores[("a", "b")], [0.9, 0.8])
    with pytest.raises(ValueError, match="repeated"):
        merge_matches([ab, PairMatches("b", "a", ab.keypoints1, ab.keypoints0, ab.confidence)])


def _grid_pair(name0: str, name1: str, cells: np.ndarray, rng) -> PairMatches:
    """A coarse-grid pair: first-image keypoints at the 8 px cell centres ``8 c + 3.5`` of ``cells``
    ``(K, 2)``, second-image keypoints anywhere."""
    k0 = 8.0 * cells + 3.5
    return PairMatches(name0, name1, k0, k0 + rng.uniform(-20, 20, k0.shape), rng.uniform(0.5, 1, len(k0)))


def test_stride_subsample_keeps_the_same_cells_in_every_pair():
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.arange(1, 41), np.arange(2, 32)), -1).reshape(-1, 2)  # 40 x 30 cells
    # two pairs with the first image "a", each seeing its own random 60 % of the cells
    pairs = [_grid_pair("a", n, grid[rng.random(len(grid)) < 0.6], rng) for n in ("b", "c")]
    lattices = {"a": coarse_lattice((1.0, 1.0))}
    origin, step = lattices["a"]
    np.testing.assert_allclose([origin, step], [[3.5, 3.5], [8.0, 8.0]])
    kept = stride_subsample(pairs, 2, lattices)
    for before, after in zip(pairs, kept, strict=True):
        node = (after.keypoints0 - origin) / 8.0
        assert np.all(np.round(node) % 2 == 0)  # only every second node in x and in y
        assert 0.2 * len(before.confidence) < len(after.confidence) < 0.3 * len(before.confidence)
        # a match is kept with its own second-image keypoint and confidence
        rows = [int(np.flatnonzero((before.keypoints0 == k).all(1))[0]) for k in after.keypoints0]
        np.testing.assert_array_equal(after.keypoints1, before.keypoints1[rows])
        np.testing.assert_array_equal(after.confidence, before.confidence[rows])
    # the cells both pairs saw survive in both or in neither: tracks through "a" stay whole
    common = {tuple(k) for k in pairs[0].keypoints0} & {tuple(k) for k in pairs[1].keypoints0}
    kept0, kept1 = ({tuple(k) for k in pm.keypoints0} for pm in kept)
    assert common and all((k in kept0) == (k in kept1) for k in common)
    assert sum(k in kept0 for k in common) > 0.2 * len(common)
    assert stride_subsample(pairs, 1, {}) == pairs


def test_stride_subsample_thins_a_pair_off_the_grid_by_the_nearest_node():
    """A prewarped pair's first-image keypoints are not cell centres: they are kept by their nearest
    node, so about a quarter of them survive, spread over the image; at 2x downscaling the lattice
    is twice as coarse in original pixels."""
    rng = np.random.default_rng(1)
    k0 = rng.uniform(0, 640, (4000, 2))
    pm = PairMatches("a", "b", k0, k0 + 1.0, rng.uniform(0.5, 1, len(k0)))
    lattices = {"a": coarse_lattice((2.0, 2.0))}
    np.testing.assert_allclose(lattices["a"], [[7.5, 7.5], [16.0, 16.0]])  # network 3.5 -> (3.5+.5)*2-.5
    (kept,) = stride_subsample([pm], 2, lattices)
    assert 0.2 * len(k0) < len(kept.confidence) < 0.3 * len(k0)
    node = np.round((kept.keypoints0 - 7.5) / 16.0)
    assert np.all(node % 2 == 0)
    assert np.abs(kept.keypoints0 - (7.5 + 16.0 * node)).max() <= 8.0 + 1e-9


# ----------------------------------------------------------------------------------------------
# Cache and COLMAP database


def fake_match(a: str, b: str):
    """A deterministic, picklable stand-in for the network's output (worker processes import it)."""
    k = float(len(a) + 2 * len(b))
    conf = np.linspace(0, 1, 3, dtype=np.float32)
    return np.full((3, 2), k, np.float32), np.full((3, 2), k + 1, np.float32), conf


class FailsOn:
    """Picklable match function that fails, as an unreadable image does, on pairs with ``bad``."""

    def __init__(self, bad: str) -> None:
        self.bad = bad

    def __call__(self, a: str, b: str):
        if self.bad in (a, b):
            raise UserError(f"cannot read image {self.bad}")
        return fake_match(a, b)


class DiesOn(FailsOn):
    """Picklable match function whose process dies (as one killed for memory does) on pairs with ``bad``."""

    def __call__(self, a: str, b: str):
        if self.bad in (a, b):
            os._exit(3)
        return fake_match(a, b)


def test_a_matching_process_that_dies_ends_the_run_with_one_line(tmp_path):
    pairs = [("a.png", "b.png"), ("b.png", "c.png"), ("c.png", "d.png"), ("d.png", "e.png")]
    with pytest.raises(UserError, match="^matching failed: a matching process ended with exit code 3$"):
        match_pairs(pairs, DiesOn("e.png"), tmp_path, "s", progress=False, jobs=2)


def test_contiguous_chunks_cover_the_items_in_order():
    from affineformer.sfm.pipeline import contiguous_chunks

    assert contiguous_chunks(list(range(7)), 3) == [[0, 1, 2], [3, 4], [5, 6]]
    assert contiguous_chunks(list(range(4)), 2) == [[0, 1], [2, 3]]
    assert contiguous_chunks(["a", "b"], 3) == [["a"], ["b"], []]


def test_matching_processes_cache_what_one_process_caches(tmp_path):
    names = [f"im{k}.png" for k in range(5)]
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:i + 3]]  # 7 pairs
    assert match_pairs(pairs, fake_match, tmp_path / "one", "s", progress=False) == (7, 0)
    assert match_pairs(pairs, fake_match, tmp_path / "two", "s", progress=False, jobs=2) == (7, 0)
    one, two = sorted((tmp_path / "one").glob("*.npz")), sorted((tmp_path / "two").glob("*.npz"))
    assert [f.name for f in one] == [f.name for f in two] and len(one) == 7
    for f, g in zip(one, two, strict=True):
        with np.load(f) as a, np.load(g) as b:
            for k in a.files:
                np.testing.assert_array_equal(a[k], b[k])
    # a rerun finds them all cached and starts no process
    assert match_pairs(pairs, FailsOn("im0.png"), tmp_path / "two", "s", progress=False, jobs=2) == (0, 7)
    # fewer than min_per_job pairs per process: matched here, by a function no worker could unpickle
    calls = []

    def here(a, b):
        calls.append((a, b))
        return fake_match(a, b)

    assert match_pairs(pairs, here, tmp_path / "three", "s", progress=False, jobs=2, min_per_job=4) == (7, 0)
    assert calls == pairs


def test_a_failing_matching_process_stops_the_run_with_its_reason(tmp_path):
    names = [f"im{k}.png" for k in range(5)]
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]  # 10 pairs, 4 of them with im4
    with pytest.raises(UserError, match="^matching failed: cannot read image im4.png$"):
        match_pairs(pairs, FailsOn("im4.png"), tmp_path, "s", progress=False, jobs=2)
    cached = [p for p in pairs if cache_path(tmp_path, p, "s").is_file()]
    assert ("im3.png", "im4.png") not in cached and not list(tmp_path.glob(".*"))  # complete files only
    for p in cached:
        with np.load(cache_path(tmp_path, p, "s")) as z:
            np.testing.assert_array_equal(z["keypoints0"], fake_match(*p)[0])
    # the rerun with the image fixed resumes: only the pairs not cached are matched
    resumed = match_pairs(pairs, fake_match, tmp_path, "s", progress=False, jobs=2)
    assert resumed == (10 - len(cached), len(cached))


def _write_and_hold(path, ready, handler: bool) -> None:
    """In a child process: start an atomic write of ``path`` and wait inside it until stopped."""
    import time

    from affineformer.io import atomic_output
    from affineformer.sfm import pipeline

    if handler:
        pipeline._exit_on_sigterm()
    with atomic_output(path):
        ready.set()
        time.sleep(60)


@pytest.mark.parametrize("handler", [True, False])
def test_a_worker_stopped_while_it_writes_leaves_no_temporary_file(tmp_path, handler):
    """match_in_processes stops the other workers when one fails (terminate: SIGTERM). A worker with
    the SIGTERM handler of its workers removes the file it was writing; without it (the control) the
    temporary file stays, which is what made the failure test above flaky under load."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    proc = ctx.Process(target=_write_and_hold, args=(tmp_path / "pair.npz", ready, handler))
    proc.start()
    assert ready.wait(60)
    proc.terminate()
    proc.join(30)
    left = [p.name for p in tmp_path.iterdir()]
    if handler:
        assert proc.exitcode == 143 and left == []
    else:
        assert proc.exitcode == -15 and len(left) == 1 and left[0].startswith(".pair.npz.")


def test_cache_resume_and_missing(tmp_path):
    calls = []

    def fake_pair_results(a, b):  # a deterministic stand-in for the network's output
        calls.append((a, b))
        k = float(len(a) + len(b))
        return np.full((3, 2), k, np.float32), np.full((3, 2), k + 1, np.float32), np.ones(3, np.float32)

    pairs = [("x.png", "y.png"), ("x.png", "zz.png"), ("y.png", "zz.png")]
    assert match_pairs(pairs[:1], fake_pair_results, tmp_path, "s1", progress=False) == (1, 0)
    assert match_pairs(pairs, fake_pair_results, tmp_path, "s1", progress=False) == (2, 1)
    assert calls == pairs  # the first pair was not matched twice
    loaded = load_all(pairs, tmp_path, "s1")
    np.testing.assert_array_equal(loaded[1].keypoints1, np.full((3, 2), 12.0))
    with pytest.raises(UserError, match="3 pair"):  # other settings: nothing cached for them
        load_all(pairs, tmp_path, "s2")
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_database_contents(tmp_path):
    pycolmap = import_pycolmap()
    names, cams, faces = render_scene(tmp_path, n_views=3)
    pms = [
        PairMatches(names[i], names[j], *ground_truth_matches(cams, faces, i, j), np.ones(0))
        for i, j in ((0, 1), (1, 2))
    ]
    for pm in pms:
        pm.confidence = np.linspace(1, 0.5, len(pm.keypoints0))
    merged = merge_matches(pms)
    db_path = tmp_path / "database.db"
    ids = write_database(db_path, tmp_path, merged, camera_mode="single")
    db = pycolmap.Database.open(str(db_path))
    try:
        assert db.num_images() == 3 and db.num_cameras() == 1
        cam = db.read_all_cameras()[0]
        assert (cam.width, cam.height) == (W, H)
        for name in names:
            np.testing.assert_allclose(
                db.read_keypoints(ids[name])[:, :2], merged.keypoints[name] + COLMAP_OFFSET, atol=1e-4
            )
        for (n0, n1), m in merged.matches.items():
            np.testing.assert_array_equal(db.read_matches(ids[n0], ids[n1]), m)
        assert db.num_matched_image_pairs() == 2
    finally:
        db.close()
    assert verify_matches(db_path) == 2  # exact box projections are geometrically consistent
    db = pycolmap.Database.open(str(db_path))
    try:
        tvg = db.read_two_view_geometry(ids[names[0]], ids[names[1]])
        assert len(tvg.inlier_matches) >= 0.95 * len(merged.matches[(names[0], names[1])])
    finally:
        db.close()


def _umeyama_residual(a: np.ndarray, b: np.ndarray) -> float:
    """RMS distance after the best similarity transform mapping ``a`` onto ``b``, relative to b's spread."""
    ma, mb = a.mean(0), b.mean(0)
    ac, bc = a - ma, b - mb
    U, S, Vt = np.linalg.svd(bc.T @ ac)
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / (ac**2).sum()
    res = bc - s * ac @ R.T
    return float(np.sqrt((res**2).sum(1).mean()) / np.sqrt((bc**2).sum(1).mean()))


def test_mapping_recovers_box_cameras(tmp_path):
    """End to end from exact correspondences: all views registered, sub-pixel error, right poses."""
    images, names, cams, gt = box_with_matches(tmp_path)
    out = tmp_path / "out"
    pairs = make_pairs(names, "exhaustive")
    match_pairs(pairs, gt, out / "matches", "gt", progress=False)
    merged, verified, summary = reconstruct_from_cache(pairs, images, out, "gt", camera_mode="single")
    assert verified == 6
    assert summary.num_registered == 4 and summary.num_points3D > 300
    assert summary.mean_reprojection_error < 1.0
    pycolmap = import_pycolmap()
    rec = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    est = np.array([rec.find_image_with_name(n).projection_center() for n in names])
    true = np.array([-R.T @ t for R, t in cams])
    assert _umeyama_residual(est, true) < 0.02
    # run_mapping on the same database again gives the same model size (seeded mapper), also with
    # fewer global bundle adjustments, and the same cameras
    again = run_mapping(out / "database.db", images, tmp_path / "again")
    assert again.num_registered == 4
    for kwargs in ({"global_ba_growth": 2.0}, {"global_ba_refinements": 1}, {"ba_tolerance": 1e-6}):
        sparse = run_mapping(out / "database.db", images, tmp_path / f"sparse-{next(iter(kwargs))}", **kwargs)
        assert sparse.num_registered == 4
        rec = pycolmap.Reconstruction(str(sparse.path))
        est = np.array([rec.find_image_with_name(n).projection_center() for n in names])
        assert _umeyama_residual(est, true) < 0.02
    from affineformer.sfm.database import mapping_options

    assert mapping_options(global_ba_refinements=1).ba_global_max_refinements == 1
    assert mapping_options().ba_global_max_refinements == 5  # COLMAP's
    with pytest.raises(ValueError, match="global_ba_refinements"):
        mapping_options(global_ba_refinements=0)
    tolerant = mapping_options(ba_tolerance=1e-6)
    assert tolerant.ba_global_function_tolerance == tolerant.ba_local_function_tolerance == 1e-6
    assert mapping_options().ba_local_function_tolerance == 0.0  # COLMAP's
    with pytest.raises(ValueError, match="ba_tolerance"):
        mapping_options(ba_tolerance=-1.0)


def test_track_roots_are_the_connected_components_of_the_matches():
    """Keypoints laid end to end (image 1: 0-2, image 2: 3-5, image 3: 6-7): the matches 1.0-2.1,
    2.1-3.0 and 1.2-2.2 make the tracks {0, 4, 6} and {2, 5}; unmatched keypoints are their own."""
    from affineformer.sfm.database import track_roots

    pairs = [(1, 2, np.array([[0, 1], [2, 2]])), (2, 3, np.array([[1, 0]]))]
    roots = track_roots(pairs, {1: 0, 2: 3, 3: 6}, 8)
    assert roots.tolist() == [0, 1, 2, 3, 0, 2, 0, 7]


def test_map_share_maps_whole_tracks_of_a_subset_then_triangulates_every_track(tmp_path, monkeypatch):
    """``map_share``: the subset database keeps every match of a kept track and none of a dropped one
    (its share of the tracks near the asked one), the mapper runs on it, and the point triangulator
    (the real ``pycolmap.triangulate_points``, through a recording wrapper) brings back the full
    database's points into the box's true cameras."""
    from affineformer.sfm.database import subset_tracks_database, track_roots, verified_pairs

    images, names, cams, gt = box_with_matches(tmp_path)
    out = tmp_path / "out"
    pairs = make_pairs(names, "exhaustive")
    match_pairs(pairs, gt, out / "matches", "gt", progress=False)
    _, _, full = reconstruct_from_cache(pairs, images, out, "gt", camera_mode="single")
    pycolmap = import_pycolmap()
    kept, total = subset_tracks_database(out / "database.db", tmp_path / "subset.db", 0.4)
    assert 0.25 * total < kept < 0.55 * total

    def geometry_pairs(path):
        db = pycolmap.Database.open(str(path))
        try:
            rows, _, offsets, n = verified_pairs(db)
        finally:
            db.close()
        return rows, offsets, n

    rows, offsets, n = geometry_pairs(out / "database.db")
    sub, sub_offsets, sub_n = geometry_pairs(tmp_path / "subset.db")
    assert (sub_offsets, sub_n) == (offsets, n)  # the same images and keypoints
    roots = track_roots(rows, offsets, n)
    kept_roots = {int(roots[m[k, 0] + offsets[a]]) for a, _, m in sub for k in range(len(m))}
    for a, b, m in rows:  # a match stays exactly when its track was kept
        stays = {tuple(x) for x in next(ms for aa, bb, ms in sub if (aa, bb) == (a, b)).tolist()}
        for x in m.tolist():
            assert (tuple(x) in stays) == (int(roots[x[0] + offsets[a]]) in kept_roots)
    calls, mapped = [], []
    real = pycolmap.triangulate_points
    monkeypatch.setattr(pycolmap, "triangulate_points", lambda *a, **k: calls.append(a) or real(*a, **k))
    real_mapping = pycolmap.incremental_mapping

    def mapping(database, *a, **k):  # which database the mapper read, and how many points it made
        models = real_mapping(database, *a, **k)
        mapped.append((Path(database).name, max(r.num_points3D() for r in models.values())))
        return models

    monkeypatch.setattr(pycolmap, "incremental_mapping", mapping)
    summary = run_mapping(out / "database.db", images, tmp_path / "shared", map_share=0.4)
    assert len(calls) == 1 and summary.num_registered == 4
    assert len(mapped) == 1 and mapped[0][0] == "subset.db" and mapped[0][1] < 0.6 * full.num_points3D
    assert summary.num_points3D >= 0.95 * full.num_points3D and summary.mean_reprojection_error < 1.0
    rec = pycolmap.Reconstruction(str(summary.path))
    est = np.array([rec.find_image_with_name(n).projection_center() for n in names])
    assert _umeyama_residual(est, np.array([-R.T @ t for R, t in cams])) < 0.02
    with pytest.raises(ValueError, match="share"):
        subset_tracks_database(out / "database.db", tmp_path / "none.db", 0.0)


def test_global_mapper_recovers_box_cameras(tmp_path, monkeypatch):
    """The global mapper (GLOMAP in pycolmap) on the box scene's exact correspondences: all four views,
    the true camera centres up to a similarity, sub-pixel error; positioned on a subset of 50 tracks per
    view, the re-triangulation still brings back as many points as with every track."""
    from affineformer.sfm.database import global_options

    images, names, cams, gt = box_with_matches(tmp_path)
    out = tmp_path / "out"
    pairs = make_pairs(names, "exhaustive")
    match_pairs(pairs, gt, out / "matches", "gt", progress=False)
    pycolmap = import_pycolmap()
    calls = []  # the real global mapper ran, through a recording wrapper
    real = pycolmap.global_mapping
    monkeypatch.setattr(pycolmap, "global_mapping", lambda *a, **k: calls.append(a) or real(*a, **k))
    true = np.array([-R.T @ t for R, t in cams])
    points = {}
    for tracks in (None, 50):
        _, verified, summary = reconstruct_from_cache(pairs, images, out, "gt", camera_mode="single",
                                                      mapper="global", tracks_per_view=tracks)
        assert verified == 6
        assert summary.num_registered == 4 and summary.num_points3D > 300
        assert summary.mean_reprojection_error < 1.0
        rec = pycolmap.Reconstruction(str(summary.path))
        est = np.array([rec.find_image_with_name(n).projection_center() for n in names])
        assert _umeyama_residual(est, true) < 0.02
        points[tracks] = summary.num_points3D
    assert points[50] >= 0.95 * points[None] and len(calls) == 2
    assert global_options(tracks_per_view=50).mapper.track_required_tracks_per_view == 50
    bounded = global_options(max_error=1.0, focal=500.0).mapper
    assert bounded.max_normalized_reproj_error == 1.0 / 500.0 == 0.002
    retri = bounded.retriangulation
    assert retri.merge_max_reproj_error == retri.complete_max_reproj_error == 1.0
    looser = global_options(max_error=1.0, focal=500.0, filter_error=4.0).mapper
    assert looser.max_normalized_reproj_error == 0.008
    with pytest.raises(ValueError, match="filter_error"):
        global_options(max_error=1.0, focal=500.0, filter_error=0.0)
    fixed = global_options(fixed_intrinsics=True).mapper.bundle_adjustment
    assert not (fixed.refine_focal_length or fixed.refine_principal_point or fixed.refine_extra_params)
    with pytest.raises(ValueError, match="tracks_per_view"):
        global_options(tracks_per_view=0)
    with pytest.raises(ValueError, match="mapper"):
        run_mapping(out / "database.db", images, tmp_path / "bad", mapper="hierarchical")


def test_filter_and_adjust_removes_exactly_the_observations_beyond_the_bound(tmp_path):
    """``sfm.refine.filter_and_adjust`` on the box model: it removes every observation reprojected
    farther than the bound (and the rest of any point left with one), nothing else, and the bundle
    adjustment after it leaves no observation much beyond the bound."""
    from affineformer.sfm.refine import filter_and_adjust

    images, names, cams, gt = box_with_matches(tmp_path)

    out = tmp_path / "out"
    pairs = make_pairs(names, "exhaustive")
    match_pairs(pairs, gt, out / "matches", "gt", progress=False)
    _, _, summary = reconstruct_from_cache(pairs, images, out, "gt", camera_mode="single")
    rec = import_pycolmap().Reconstruction(str(summary.path))

    def errors(point) -> np.ndarray:
        out = []
        for el in point.track.elements:
            image = rec.images[el.image_id]
            uv = rec.cameras[image.camera_id].img_from_cam(image.cam_from_world() * point.xyz)
            out.append(np.linalg.norm(uv - image.points2D[el.point2D_idx].xy))
        return np.array(out)

    bound = 0.25  # the exact matches carry 0.15 px of noise per axis: some observations lie beyond
    expected = 0
    for point in rec.points3D.values():
        err = errors(point)
        kept = int((err <= bound).sum())
        expected += len(err) - kept if kept >= 2 else len(err)
    assert expected > 0
    total = sum(p.track.length() for p in rec.points3D.values())
    assert filter_and_adjust(rec, bound) == expected
    assert sum(p.track.length() for p in rec.points3D.values()) == total - expected
    assert max(errors(p).max() for p in rec.points3D.values()) < bound + 0.1


def test_filter_and_adjust_passes_repeat_until_nothing_crosses_the_bound(tmp_path):
    """``filter_and_adjust(passes=N)`` (``reconstruct --final-passes``) is the single pass repeated: on
    the box model at 0.25 px the second pass finds observations the first adjustment pushed beyond the
    bound, the counts add up to those of single passes called in turn, and with enough passes the
    model settles (a last filter at the bound removes nothing) and the passes stop early."""
    import pycolmap

    from affineformer.sfm.refine import FILTER_MIN_TRI_ANGLE, filter_and_adjust

    images, names, cams, gt = box_with_matches(tmp_path)
    out = tmp_path / "out"
    pairs = make_pairs(names, "exhaustive")
    match_pairs(pairs, gt, out / "matches", "gt", progress=False)
    _, _, summary = reconstruct_from_cache(pairs, images, out, "gt", camera_mode="single")

    def observations(rec) -> int:
        return sum(p.track.length() for p in rec.points3D.values())

    bound = 0.25
    single = pycolmap.Reconstruction(str(summary.path))
    counts = [filter_and_adjust(single, bound) for _ in range(3)]
    assert counts[0] > 0 and counts[1] > 0  # the first adjustment moved observations across the bound
    repeated = pycolmap.Reconstruction(str(summary.path))
    total = observations(repeated)
    assert filter_and_adjust(repeated, bound, passes=3) == sum(counts)
    assert observations(repeated) == observations(single) == total - sum(counts)

    settled = pycolmap.Reconstruction(str(summary.path))
    removed = filter_and_adjust(settled, bound, passes=50)
    left = observations(settled)
    assert left == total - removed
    pycolmap.ObservationManager(settled).filter_all_points3D(bound, FILTER_MIN_TRI_ANGLE)
    assert observations(settled) == left  # settled: nothing beyond the bound


def _mapped_box(tmp_path):
    """The box scene mapped from its exact matches (one camera, COLMAP on one thread): image names,
    true camera centres ``(N, 3)`` in that order, and the mapping's summary."""
    images, names, cams, gt = box_with_matches(tmp_path)
    out = tmp_path / "out"
    pairs = make_pairs(names, "exhaustive")
    match_pairs(pairs, gt, out / "matches", "gt", progress=False)
    _, _, summary = reconstruct_from_cache(pairs, images, out, "gt", camera_mode="single", num_threads=1)
    return names, np.array([-R.T @ t for R, t in cams]), summary


def _focal_and_centres(rec, names, true) -> tuple[float, float]:
    """The first camera's focal length and the camera centres' residual to ``true`` after the best
    similarity (:func:`_umeyama_residual`) of a reconstruction of the box."""
    est = np.array([rec.find_image_with_name(n).projection_center() for n in names])
    return float(next(iter(rec.cameras.values())).params[0]), _umeyama_residual(est, true)


def test_robust_adjust_keeps_the_box_cameras_where_wrong_observations_bend_the_squared_loss(tmp_path):
    """``sfm.refine.robust_adjust`` (``reconstruct --final-robust``): a tenth of the box model's
    observations moved about 4 px bend a squared-loss bundle adjustment (the focal length more than
    3 px off the true 384); one Cauchy adjustment at 0.25 px from the same model keeps the focal length
    within 1 px and the camera centres where they were. A loss it does not know is refused."""
    import pycolmap

    from affineformer.sfm.refine import adjustment_options, robust_adjust

    names, true, summary = _mapped_box(tmp_path)

    def corrupted():
        rec, rng, moved = pycolmap.Reconstruction(str(summary.path)), np.random.default_rng(0), 0
        for image in rec.images.values():
            for k in range(len(image.points2D)):
                if image.points2D[k].has_point3D() and rng.random() < 0.1:
                    image.points2D[k].xy = image.points2D[k].xy + rng.normal(0.0, 4.0, 2)
                    moved += 1
        assert moved > 100
        return rec

    squared = corrupted()
    pycolmap.bundle_adjustment(squared, adjustment_options())
    robust = corrupted()
    robust_adjust(robust, "cauchy", 0.25, num_threads=1)
    f_sq, c_sq = _focal_and_centres(squared, names, true)
    f_rb, c_rb = _focal_and_centres(robust, names, true)
    assert abs(f_sq - FOCAL) > 3.0  # the wrong observations do bend the squared loss
    assert abs(f_rb - FOCAL) < 1.0 and c_rb < 0.001 < c_sq
    with pytest.raises(ValueError, match="robust loss"):
        robust_adjust(robust, "tukey", 0.25)


def test_adjustment_tolerance_stops_early_at_the_same_optimum(tmp_path):
    """``adjustment_options(tolerance=)`` (``reconstruct --ba-tolerance``) sets Ceres' function
    tolerance. From the box model with every 3D point pushed off by a known amount, an adjustment that
    stops once an iteration gains less than 1e-6 of the cost lands where the full one (COLMAP's 0)
    does: the same mean reprojection error and camera centres, the focal length within 0.1 px; a
    negative tolerance is refused."""
    from affineformer.sfm.refine import (
        adjustment_options,
        bundle_adjust,
        filter_and_adjust,
        project,
        robust_adjust,
    )

    pycolmap = import_pycolmap()
    names, true, summary = _mapped_box(tmp_path)

    def displaced():
        rec, rng = pycolmap.Reconstruction(str(summary.path)), np.random.default_rng(0)
        for point in rec.points3D.values():
            point.xyz = point.xyz + rng.normal(0.0, 0.02, 3)  # the box is 2 units wide: pixels off
        camera = next(iter(rec.cameras.values()))
        camera.params = camera.params * np.array([1.05, 1.0, 1.0, 1.0])  # and the focal length 5 % long
        return rec

    def state(rec):
        focal, centres = _focal_and_centres(rec, names, true)
        errors = []  # the reprojection errors as they are now (the model's stored ones may be older)
        for iid in rec.reg_image_ids():
            obs = [p for p in rec.images[iid].points2D if p.has_point3D()]
            proj, _ = project(rec, iid, np.array([rec.points3D[p.point3D_id].xyz for p in obs]))
            errors.append(np.linalg.norm(proj - np.array([p.xy for p in obs]), axis=1))
        return focal, centres, float(np.concatenate(errors).mean())

    options = adjustment_options(tolerance=1e-6)
    assert options.ceres.solver_options.function_tolerance == 1e-6
    assert adjustment_options().ceres.solver_options.function_tolerance == 0.0  # COLMAP's
    start = displaced()
    assert state(start)[2] > 2.0  # the adjustments have pixels to remove
    full, early = displaced(), displaced()
    bundle_adjust(full, adjustment_options())
    bundle_adjust(early, options)
    (f_full, c_full, e_full), (f_early, c_early, e_early) = state(full), state(early)
    assert abs(f_full - FOCAL) < 1.0 and c_full < 0.001  # the full adjustment finds the box
    # the same reprojection error to 1e-4 px and the same cameras; the focal length, the flattest
    # direction of the cost, within 0.1 px (both 0.7 px from the true one: the rendered keypoints')
    assert abs(e_early - e_full) < 1e-4 and c_early < 0.001 and abs(f_early - f_full) < 0.1
    # the robust and filtering adjustments take it too
    robust_adjust(early, "cauchy", 0.25, num_threads=1, tolerance=1e-6)
    filter_and_adjust(early, 1.0, tolerance=1e-6)
    assert abs(state(early)[0] - FOCAL) < 1.0
    with pytest.raises(ValueError, match="tolerance"):
        adjustment_options(tolerance=-1.0)


def test_free_gauge_and_dogleg_adjust_to_the_same_optimum_as_colmaps_two_camera_gauge(tmp_path):
    """``bundle_adjust(gauge=)`` and ``adjustment_options(strategy=)`` (``reconstruct --ba-gauge``,
    ``--ba-strategy``). With "two-cameras" it is pycolmap's own ``bundle_adjustment`` (the same model
    to 1e-9) and the first camera stays where it was; from the box model with the shared focal length
    20 % short and every point pushed off, the free gauge (the first camera moves: nothing is held)
    and the dogleg with it find the same box as COLMAP's gauge: the true focal length within 1 px and
    the camera centres up to a similarity, and the free dogleg's summary counts its iterations. Unknown
    values are refused."""
    from affineformer.sfm.refine import adjustment_options, bundle_adjust

    pycolmap = import_pycolmap()
    names, true, summary = _mapped_box(tmp_path)

    def displaced():
        rec, rng = pycolmap.Reconstruction(str(summary.path)), np.random.default_rng(1)
        for point in rec.points3D.values():
            point.xyz = point.xyz + rng.normal(0.0, 0.02, 3)
        camera = next(iter(rec.cameras.values()))
        camera.params = camera.params * np.array([0.8, 1.0, 1.0, 1.0])
        return rec

    def first_pose(rec):
        return np.asarray(rec.find_image_with_name(names[0]).cam_from_world().matrix())

    ours, theirs = displaced(), displaced()
    start = first_pose(ours)
    bundle_adjust(ours, adjustment_options(tolerance=1e-6))
    pycolmap.bundle_adjustment(theirs, adjustment_options(tolerance=1e-6))
    assert np.abs(first_pose(ours) - first_pose(theirs)).max() < 1e-9
    assert abs(ours.compute_mean_reprojection_error() - theirs.compute_mean_reprojection_error()) < 1e-9
    assert np.abs(first_pose(ours) - start).max() < 1e-12  # held
    f_two, c_two = _focal_and_centres(ours, names, true)
    assert abs(f_two - FOCAL) < 1.0 and c_two < 0.001
    iterations = {}
    for strategy in ("lm", "dogleg"):
        rec = displaced()
        result = bundle_adjust(rec, adjustment_options(tolerance=1e-6, strategy=strategy), gauge="free")
        ceres = result.ceres_summary
        iterations[strategy] = ceres.num_successful_steps + ceres.num_unsuccessful_steps
        focal, centres = _focal_and_centres(rec, names, true)
        assert abs(focal - FOCAL) < 1.0 and centres < 0.001
        assert abs(rec.compute_mean_reprojection_error() - ours.compute_mean_reprojection_error()) < 1e-3
        assert np.abs(first_pose(rec) - start).max() > 1e-6  # nothing held: the first camera moved too
    assert 0 < iterations["dogleg"] <= 100
    with pytest.raises(ValueError, match="gauge"):
        bundle_adjust(ours, adjustment_options(), gauge="three-points")
    with pytest.raises(ValueError, match="strategy"):
        adjustment_options(strategy="newton")


def test_map_prior_intrinsics_is_the_fixed_mapping_then_one_free_adjustment(tmp_path):
    """``prior_intrinsics`` (``reconstruct --map-prior-intrinsics``): the mapper keeps COLMAP's prior
    (here the box's true intrinsics: 1.2 x the larger side, centred, no distortion) exactly, and the
    model written is that mapping after one bundle adjustment with the intrinsics free, with the right
    cameras."""
    from affineformer.sfm.database import run_mapping
    from affineformer.sfm.refine import adjustment_options

    pycolmap = import_pycolmap()
    images, names, cams, gt = box_with_matches(tmp_path)
    out = tmp_path / "out"
    pairs = make_pairs(names, "exhaustive")
    match_pairs(pairs, gt, out / "matches", "gt", progress=False)
    _, _, summary = reconstruct_from_cache(pairs, images, out, "gt", camera_mode="single", num_threads=1,
                                           prior_intrinsics=True)
    assert summary.num_registered == 4
    released = pycolmap.Reconstruction(str(summary.path))

    fixed = run_mapping(out / "database.db", images, tmp_path / "fixed", num_threads=1, fixed_intrinsics=True)
    rec = pycolmap.Reconstruction(str(fixed.path))
    prior = (FOCAL, W / 2, H / 2, 0.0)  # COLMAP's pixels: the centre is W / 2, H / 2
    np.testing.assert_allclose(next(iter(rec.cameras.values())).params, prior, rtol=0, atol=1e-9)
    pycolmap.bundle_adjustment(rec, adjustment_options())
    got = next(iter(released.cameras.values())).params
    np.testing.assert_allclose(got, next(iter(rec.cameras.values())).params, rtol=1e-6, atol=1e-9)
    assert got[0] != FOCAL  # freed by the adjustment
    est = np.array([released.find_image_with_name(n).projection_center() for n in names])
    assert _umeyama_residual(est, np.array([-R.T @ t for R, t in cams])) < 0.02


def test_known_camera_params_stay_fixed_through_mapping_and_adjustment(tmp_path):
    """``camera_params`` (``reconstruct --camera-params``): the box's true SIMPLE_RADIAL intrinsics
    come out of the mapping and a final filter exactly as given, with the right cameras; a focal
    length 10 % short is kept too (so it is fixed, not a prior) and fits the views worse."""
    from affineformer.sfm.refine import filter_and_adjust

    images, names, cams, gt = box_with_matches(tmp_path)

    pairs = make_pairs(names, "exhaustive")
    centre = (K[0, 2] + COLMAP_OFFSET, K[1, 2] + COLMAP_OFFSET)  # COLMAP's pixels: W / 2, H / 2
    errors = {}
    for tag, params in (("true", (FOCAL, *centre, 0.0)), ("short", (0.9 * FOCAL, *centre, 0.0))):
        out = tmp_path / tag
        match_pairs(pairs, gt, out / "matches", "gt", progress=False)
        _, _, summary = reconstruct_from_cache(
            pairs, images, out, "gt", camera_mode="single", camera_params=params
        )
        assert summary.num_registered == 4
        rec = import_pycolmap().Reconstruction(str(summary.path))
        np.testing.assert_array_equal(next(iter(rec.cameras.values())).params, params)
        filter_and_adjust(rec, 4.0, fixed_intrinsics=True)
        np.testing.assert_array_equal(next(iter(rec.cameras.values())).params, params)
        errors[tag] = rec.compute_mean_reprojection_error()
        if tag == "true":
            est = np.array([rec.find_image_with_name(n).projection_center() for n in names])
            assert _umeyama_residual(est, np.array([-R.T @ t for R, t in cams])) < 0.02
    assert errors["short"] > errors["true"]  # (the box barely constrains the focal length: 0.149 vs 0.135)


def _map_each_value(tmp_path, images, names, gt, option, values, **kwargs):
    """``reconstruct_from_cache`` of the box views' exact matches (all pairs, one camera, 1 px) once per
    value of ``option``, each into ``out-<value>``: the summaries and stage timings by value (every
    run verifies all six pairs)."""
    pairs = make_pairs(names, "exhaustive")
    summaries, timings = {}, {}
    for value in values:
        out = tmp_path / f"out-{value}"
        match_pairs(pairs, gt, out / "matches", "gt", progress=False)
        timings[value] = {}
        _, verified, summaries[value] = reconstruct_from_cache(
            pairs, images, out, "gt", camera_mode="single", max_error=1.0, timings=timings[value],
            **{option: value}, **kwargs,
        )
        assert verified == 6
    return summaries, timings


def test_low_parallax_maps_only_with_the_retry_from_a_lower_initial_angle(tmp_path):
    """Four box views 1 degree apart on their orbit (3 in all): no pair reaches the 4 degrees of
    COLMAP's last initialisation, so the mapping registers nothing; the retry from 4 degrees (relaxed
    to 2 and 1 by the mapper) registers all four with the right cameras and focal length."""
    images, names, cams, gt = box_with_matches(tmp_path, azimuths=(40.0, 43.0))
    summaries, timings = _map_each_value(tmp_path, images, names, gt, "retry_init_angle", (None, 4.0))
    assert summaries[None].num_registered == 0 and "mapping_retry" not in timings[None]
    retried = summaries[4.0]
    assert retried.num_registered == 4 and retried.init_min_tri_angle == 4.0
    assert "mapping_retry" in timings[4.0]
    rec = import_pycolmap().Reconstruction(str(retried.path))
    est = np.array([rec.find_image_with_name(n).projection_center() for n in names])
    assert _umeyama_residual(est, np.array([-R.T @ t for R, t in cams])) < 0.02
    assert abs(next(iter(rec.cameras.values())).focal_length - FOCAL) < 0.02 * FOCAL


def test_first_mapping_from_a_lower_initial_angle_is_the_retrys_mapping(tmp_path):
    """``init_angle`` (``reconstruct --init-angle``): the low-parallax box views above, mapped first from
    4 degrees, register all four in the first mapping, the model of the retry from 4 degrees (the same
    search: 4, 2, 1), with no retry run; a retry from the first mapping's own angle would repeat it
    and does not run. ``local_ba_refinements`` reaches COLMAP's options, and one round still maps the
    box with its true cameras."""
    from affineformer.sfm.database import COLMAP_LOCAL_BA_REFINEMENTS, mapping_options

    images, names, cams, gt = box_with_matches(tmp_path, azimuths=(40.0, 43.0))
    retried, _ = _map_each_value(tmp_path / "retry", images, names, gt, "retry_init_angle", (4.0,))
    first, timings = _map_each_value(tmp_path / "first", images, names, gt, "init_angle", (4.0,),
                                     retry_init_angle=4.0)
    assert first[4.0].num_registered == 4 and first[4.0].init_min_tri_angle == 4.0
    assert "mapping_retry" not in timings[4.0]
    a = import_pycolmap().Reconstruction(str(retried[4.0].path))
    b = import_pycolmap().Reconstruction(str(first[4.0].path))
    assert a.num_points3D() == b.num_points3D()
    for n in names:
        np.testing.assert_allclose(b.find_image_with_name(n).projection_center(),
                                   a.find_image_with_name(n).projection_center(), atol=1e-9)
    assert COLMAP_LOCAL_BA_REFINEMENTS == 2 and mapping_options().ba_local_max_refinements == 2
    assert mapping_options(local_ba_refinements=1).ba_local_max_refinements == 1
    with pytest.raises(ValueError, match="local_ba_refinements"):
        mapping_options(local_ba_refinements=0)
    (tmp_path / "healthy").mkdir()
    images, names, cams, gt = box_with_matches(tmp_path / "healthy")
    one, _ = _map_each_value(tmp_path / "healthy", images, names, gt, "local_ba_refinements", (1,))
    rec = import_pycolmap().Reconstruction(str(one[1].path))
    assert rec.num_reg_images() == 4
    est = np.array([rec.find_image_with_name(n).projection_center() for n in names])
    assert _umeyama_residual(est, np.array([-R.T @ t for R, t in cams])) < 0.02


def test_global_retry_maps_a_failed_incremental_mapping_again(tmp_path):
    """``partial_share`` (``reconstruct --retry-partial``): the low-parallax box views, with the
    incremental mapper's own retry off, register nothing; the global mapper, which needs no initial
    pair, then registers all four with the true camera centres (up to a similarity), and that model is
    the one kept on disk. A mapping that registers every image is not mapped again, and of two
    mappings the one with more images, then points, is kept (the first on a tie)."""
    from affineformer.sfm.pipeline import keep_larger, partially_registered

    assert partially_registered(13, 40, 0.9) and not partially_registered(40, 40, 0.9)
    assert partially_registered(0, 4, 0.9) and not partially_registered(0, 0, 0.9)
    assert not partially_registered(36, 40, 0.9) and partially_registered(35, 40, 0.9)
    images, names, cams, gt = box_with_matches(tmp_path, azimuths=(40.0, 43.0))
    summaries, timings = _map_each_value(tmp_path, images, names, gt, "partial_share", (None, 0.9),
                                         retry_init_angle=None, num_threads=1)
    assert summaries[None].num_registered == 0 and "mapping_global_retry" not in timings[None]
    retried = summaries[0.9]
    assert "mapping_global_retry" in timings[0.9] and retried.partial_registered == 0
    assert retried.num_registered == 4 and retried.mapper == "global"
    assert retried.path == tmp_path / "out-0.9" / "sparse" / "0"
    assert sorted(p.name for p in (tmp_path / "out-0.9").glob("sparse*")) == ["sparse"]
    rec = import_pycolmap().Reconstruction(str(retried.path))
    assert rec.num_reg_images() == 4 and rec.num_points3D() == retried.num_points3D
    est = np.array([rec.find_image_with_name(n).projection_center() for n in names])
    assert _umeyama_residual(est, np.array([-R.T @ t for R, t in cams])) < 0.02
    # (its focal length is far off at 1 degree between views; the incremental retry from 4 degrees,
    # which runs first by default, recovers it: test_low_parallax_maps_only_with_the_retry_...)
    # a healthy mapping is not mapped again
    (tmp_path / "healthy").mkdir()
    images, names, _, gt = box_with_matches(tmp_path / "healthy")
    pairs = make_pairs(names, "exhaustive")
    out, t = tmp_path / "healthy" / "out", {}
    match_pairs(pairs, gt, out / "matches", "gt", progress=False)
    _, _, healthy = reconstruct_from_cache(pairs, images, out, "gt", camera_mode="single", partial_share=0.9,
                                           timings=t)
    assert healthy.num_registered == 4 and healthy.partial_registered is None
    assert "mapping_global_retry" not in t
    # keep_larger on a tie keeps the first and removes the other folder
    import shutil

    shutil.copytree(out / "sparse", out / "sparse-copy")
    kept = keep_larger(healthy, healthy, out / "sparse", out / "sparse-copy", partial_registered=4)
    assert kept.path == healthy.path and kept.partial_registered == 4 and not (out / "sparse-copy").exists()


def test_reconstruct_retries_a_low_parallax_mapping_and_says_so(tmp_path, capsys):
    """``affineformer reconstruct --merge`` on cached exact matches of the low-parallax box views (1
    degree apart): the default retry maps them (exit 0, and it says the first mapping failed); with
    ``--retry-init-angle 0`` the global retry maps them and says so; with ``--retry-partial 0`` as well
    it fails with a one-line error and exit 1."""
    from affineformer import cli
    from affineformer.commands.reconstruct import matcher_settings, settle_options

    images, names, _, gt = box_with_matches(tmp_path, azimuths=(40.0, 43.0))
    cases = (([], 0), (["--retry-init-angle", "0"], 0),
             (["--retry-init-angle", "0", "--retry-partial", "0"], 1))
    for extra, code in cases:
        out = tmp_path / f"out{len(extra)}"
        argv = ["reconstruct", str(images), str(out), "--merge", "--camera-mode", "single", "--quiet",
                "--refine-tracks", "0", *extra]
        args = cli.build_parser().parse_args(argv)
        settle_options(args)  # as run() does before it keys the cache
        pairs = make_pairs(names, "exhaustive")
        match_pairs(pairs, gt, out / "matches", matcher_settings(args), progress=False)
        assert cli.main(argv) == code
        captured = capsys.readouterr()
        if code == 0 and not extra:
            assert "first mapping registered nothing" in captured.out
            assert "registered 4/4 images" in captured.out and "global mapper" not in captured.out
        elif code == 0:  # without the incremental retry, the global retry (--retry-partial) maps them
            assert "first mapping registered nothing" not in captured.out
            assert ("the incremental mapping registered 0 of 4 images, below --retry-partial's 90 %; mapped "
                    "again with the global mapper: kept the global mapper's model") in captured.out
            assert "registered 4/4 images" in captured.out
        else:
            assert captured.err.strip().splitlines()[-1] == (
                "reconstruction failed: COLMAP could not register any image pair")


def test_collapse_note_flags_street_788_and_not_the_healthy_models():
    """``reconstruct``'s warning for a collapsed model: street-788's mapped model (2234 3D points for
    393746 merged keypoints) is flagged, with the options to try; the healthy models of rounds 13
    and 14 (the lowest share: street-791, 14601 of 110368) are not; a run that already fixed the
    intrinsics gets the warning without that advice."""
    from affineformer.commands.reconstruct import collapse_note

    note = collapse_note(2234, 393746, False)
    assert note is not None and "0.6 %" in note and "--map-prior-intrinsics" in note
    assert collapse_note(14601, 110368, False) is None
    given = collapse_note(2234, 393746, True)
    assert given is not None and "--map-prior-intrinsics" not in given
    assert collapse_note(0, 0, False) is None


def test_collapse_retry_maps_again_on_the_prior_and_keeps_the_larger_model(tmp_path):
    """``collapse_share`` (``reconstruct --retry-collapsed``): a healthy model (the box's exact matches)
    is not mapped again at the default 3 %; forced (a share above the box's), the mapping runs again on
    the prior intrinsics, and the model kept on disk is the one of the two mappings with more
    registered images, then 3D points, with no leftover folder. ``collapsed`` flags street-788's
    mapped model (2234 3D points for 393746 keypoints) and not street-791's (14601 of 110368)."""
    from affineformer.commands.reconstruct import COLLAPSED_SHARE
    from affineformer.sfm.pipeline import collapsed

    pycolmap = import_pycolmap()
    assert collapsed(2234, 393746, COLLAPSED_SHARE) and not collapsed(14601, 110368, COLLAPSED_SHARE)
    assert not collapsed(0, 0, COLLAPSED_SHARE)
    images, names, cams, gt = box_with_matches(tmp_path)
    pairs = make_pairs(names, "exhaustive")
    runs = {}
    cases = (("free", {}), ("prior", {"prior_intrinsics": True}),
             ("healthy", {"collapse_share": COLLAPSED_SHARE}), ("forced", {"collapse_share": 0.9}))
    for name, kwargs in cases:
        out = tmp_path / name
        match_pairs(pairs, gt, out / "matches", "gt", progress=False)
        timings = {}
        merged, _, summary = reconstruct_from_cache(pairs, images, out, "gt", camera_mode="single",
                                                    num_threads=1, timings=timings, **kwargs)
        runs[name] = (summary, timings)
    n_kp = sum(len(k) for k in merged.keypoints.values())
    free, prior = runs["free"][0], runs["prior"][0]
    assert free.num_points3D >= COLLAPSED_SHARE * n_kp > 0  # healthy: no retry
    assert "mapping_prior_retry" not in runs["healthy"][1]
    assert runs["healthy"][0].num_points3D == free.num_points3D and not runs["healthy"][0].prior_intrinsics
    forced, timings = runs["forced"]
    assert "mapping_prior_retry" in timings and free.num_points3D < 0.9 * n_kp
    assert forced.collapsed_points3D == free.num_points3D and runs["healthy"][0].collapsed_points3D is None
    best = max((free, prior), key=lambda s: (s.num_registered, s.num_points3D))
    assert (forced.num_registered, forced.num_points3D) == (best.num_registered, best.num_points3D)
    assert forced.prior_intrinsics == (best is prior) and forced.path == tmp_path / "forced" / "sparse" / "0"
    rec = pycolmap.Reconstruction(str(forced.path))
    assert rec.num_points3D() == forced.num_points3D and rec.num_reg_images() == 4
    assert sorted(p.name for p in (tmp_path / "forced").glob("sparse*")) == ["sparse"]
    est = np.array([rec.find_image_with_name(n).projection_center() for n in names])
    assert _umeyama_residual(est, np.array([-R.T @ t for R, t in cams])) < 0.02


def test_reconstruct_warns_of_a_collapsed_model(tmp_path, capsys, monkeypatch):
    """The warning reaches the run's stderr (the box's model is healthy, so the share is raised to
    flag it, which also makes the run map again on the prior and say so) and the run still succeeds
    with its model; with the retry off (``--retry-collapsed 0``) the warning names the options."""
    from affineformer import cli
    from affineformer.commands import reconstruct
    from affineformer.commands.reconstruct import matcher_settings, settle_options

    images, names, _, gt = box_with_matches(tmp_path)
    out = tmp_path / "out"
    argv = ["reconstruct", str(images), str(out), "--merge", "--camera-mode", "single", "--quiet",
            "--refine-tracks", "0"]
    args = cli.build_parser().parse_args(argv)
    settle_options(args)
    match_pairs(make_pairs(names, "exhaustive"), gt, out / "matches", matcher_settings(args), progress=False)
    assert cli.main(argv) == 0
    assert "collapsed" not in capsys.readouterr().err
    monkeypatch.setattr(reconstruct, "COLLAPSED_SHARE", 0.9)
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    assert "the model has probably collapsed" in captured.err and "registered 4/4 images" in captured.out
    assert "below --retry-collapsed's 90 %); mapped again on the prior intrinsics" in captured.out
    assert "--map-prior-intrinsics" not in captured.err  # the retry already did what it would advise
    assert cli.main([*argv, "--retry-collapsed", "0"]) == 0
    captured = capsys.readouterr()
    assert "--map-prior-intrinsics" in captured.err and "mapped again" not in captured.out


def test_reconstruct_camera_params_reach_the_model(tmp_path):
    """``affineformer reconstruct --merge --camera-params F,CX,CY`` on cached exact matches of the box:
    the model's shared camera is exactly the one given (radial term 0)."""
    from affineformer import cli
    from affineformer.commands.reconstruct import matcher_settings, settle_options

    images, names, _, gt = box_with_matches(tmp_path)
    out = tmp_path / "out"
    given = f"{FOCAL:g},{W / 2:g},{H / 2:g}"
    argv = ["reconstruct", str(images), str(out), "--merge", "--camera-mode", "single", "--quiet",
            "--refine-tracks", "0", "--camera-params", given]
    args = cli.build_parser().parse_args(argv)
    settle_options(args)
    match_pairs(make_pairs(names, "exhaustive"), gt, out / "matches", matcher_settings(args), progress=False)
    assert cli.main(argv) == 0
    rec = import_pycolmap().Reconstruction(str(out / "sparse" / "0"))
    assert rec.num_reg_images() == 4
    np.testing.assert_array_equal(next(iter(rec.cameras.values())).params, [FOCAL, W / 2, H / 2, 0.0])


def test_match_cache_key_follows_the_weights_file(tmp_path):
    """New weights, or new inference defaults written into a file, never reuse cached matches."""
    import argparse
    import os

    from affineformer.commands.reconstruct import matcher_settings

    w = tmp_path / "w.safetensors"
    w.write_bytes(b"weights")
    args = argparse.Namespace(
        variant="light", weights=str(w), max_size=None, threshold=None, prewarp=None, precision="fp32",
        device="cpu",
    )
    before = matcher_settings(args)
    os.utime(w, (1, 1))
    assert matcher_settings(args) != before
    touched = matcher_settings(args)
    args.prewarp = "similarity"  # an explicit prewarp changes what is matched
    assert matcher_settings(args) != touched
    prewarped = matcher_settings(args)
    args.precision = "bf16"  # and so does the precision
    assert matcher_settings(args) != prewarped
    shipped = argparse.Namespace(
        variant="light", weights="default", max_size=None, threshold=None, prewarp=None, precision="auto",
        device="cpu",
    )
    assert "affineformer-light.safetensors" in matcher_settings(shipped)


def test_reconstruct_turns_the_overlap_check_off_unless_asked(tmp_path):
    """COLMAP verifies every pair itself: the matcher's two-view overlap check (the weights' default
    ``min_verified_matches``) is off in ``reconstruct`` unless ``--min-verified`` is given, and the
    value is part of the match cache key."""
    from affineformer import cli
    from affineformer.commands.reconstruct import matcher_settings, run
    from affineformer.errors import UserError

    parser = cli.build_parser()
    for given, expected in ((None, 0), (40, 40)):
        argv = ["reconstruct", str(tmp_path), str(tmp_path / "out"), "--quantum", "0"]
        args = parser.parse_args(argv + ([] if given is None else ["--min-verified", str(given)]))
        assert args.min_verified == given
        with pytest.raises(UserError, match="quantum"):  # stops at the first option check
            run(args)
        assert args.min_verified == expected
        assert f'"min_verified": {expected}' in matcher_settings(args)


def test_reconstruct_has_its_own_confidence_floor():
    """docs/design.md "SfM defaults": ``reconstruct`` keeps matches of calibrated confidence 0.8 or
    more unless told otherwise; ``match`` takes the weights' validated floor (None here: the file's
    value applies, 0.8 for the shipped file, tests/test_matcher.py)."""
    from affineformer import cli
    from affineformer.commands.reconstruct import MIN_CONFIDENCE

    parser = cli.build_parser()
    assert MIN_CONFIDENCE == 0.8
    assert parser.parse_args(["reconstruct", "a", "b"]).min_confidence == MIN_CONFIDENCE
    assert parser.parse_args(["reconstruct", "a", "b", "--min-confidence", "0"]).min_confidence == 0.0
    assert parser.parse_args(["match", "a.png", "b.png", "-o", "m.npz"]).min_confidence is None
    assert parser.parse_args(["eval", "pose", "--benchmark", "synthetic"]).min_confidence is None


def test_reconstruct_defaults_of_the_sfm_rounds():
    """docs/design.md "SfM defaults", rounds 3-7: ``reconstruct`` keeps every match (round 5's stride 2
    undone in round 7), hands COLMAP a 1 px error bound and refines the tracks once, except with the
    ONNX backend, whose graph has no fine features to read (there it is off unless asked for, and
    asking is an error)."""
    import argparse

    from affineformer import cli
    from affineformer.commands.reconstruct import KEYPOINT_STRIDE, MAX_ERROR, REFINE_TRACKS, run

    assert (MAX_ERROR, REFINE_TRACKS, KEYPOINT_STRIDE) == (1.0, 1, 1)  # round 7 undid round 5's stride 2
    args = cli.build_parser().parse_args(["reconstruct", "a", "b"])
    assert args.max_error == MAX_ERROR and args.refine_tracks is None  # resolved in run()
    assert args.keypoint_stride == KEYPOINT_STRIDE and not args.coarse_tracks
    ns = argparse.Namespace(
        **{**vars(args), "refine_tracks": None, "backend": "onnxruntime", "images": "/nonexistent"}
    )
    with pytest.raises(UserError, match="not found"):  # gets past the refinement check
        run(ns)
    assert ns.refine_tracks == 0
    assert ns.extend_tracks is False  # the extension follows the refinement it needs
    ns = argparse.Namespace(**{**vars(args), "refine_tracks": 1, "backend": "onnxruntime"})
    with pytest.raises(UserError, match="--refine-tracks"):
        run(ns)
    # rounds 7 and 8: the track extension is on with the refinement, the mapper's growth factor is 2
    from affineformer.commands.reconstruct import EXTEND_TRACKS, GLOBAL_BA_GROWTH

    assert (EXTEND_TRACKS, GLOBAL_BA_GROWTH) == (True, 2.0) and args.global_ba_growth == GLOBAL_BA_GROWTH
    ns = argparse.Namespace(**{**vars(args), "images": "/nonexistent"})
    with pytest.raises(UserError, match="not found"):
        run(ns)
    assert ns.refine_tracks == REFINE_TRACKS and ns.extend_tracks is True
    # rounds 9 and 23: the extension tries at most EXTEND_VIEWS views per track where it runs; without
    # it the limit stays off, and no error; round 23: the refiner makes REFINE_PASSES passes where the
    # refinement runs, and none is set without it
    from affineformer.commands.reconstruct import EXTEND_VIEWS, REFINE_PASSES, settle_options

    assert (EXTEND_VIEWS, REFINE_PASSES) == (2, 2)
    assert (ns.extend_views, ns.refine_passes) == (EXTEND_VIEWS, REFINE_PASSES)
    # round 23: the adjustments after the mapping solve with the dogleg and a free gauge
    from affineformer.commands.reconstruct import BA_GAUGE, BA_STRATEGY, adjustment_solver

    assert (BA_GAUGE, BA_STRATEGY) == ("free", "dogleg")
    assert adjustment_solver(ns) == {"tolerance": 1e-6, "strategy": "dogleg", "gauge": "free"}
    for off in (["--no-extend-tracks"], ["--refine-tracks", "0"]):
        ns = cli.build_parser().parse_args(["reconstruct", "a", "b", *off])
        settle_options(ns)
        assert ns.extend_views == 0
        assert ns.refine_passes == (0 if "--refine-tracks" in off else REFINE_PASSES)
    zero = ["--extend-views", "0", "--refine-passes", "0"]
    ns = cli.build_parser().parse_args(["reconstruct", "a", "b", *zero])
    settle_options(ns)  # 0: every covisible view, as before round 9
    assert (ns.extend_views, ns.refine_passes) == (0, 0)
    ns = cli.build_parser().parse_args(["reconstruct", "a", "b", "--no-extend-tracks", "--extend-views", "3"])
    with pytest.raises(UserError, match="--extend-views"):
        settle_options(ns)
    # low parallax: a mapping that registers nothing is retried from a 4 degree initial angle; 0 is
    # off, and COLMAP's own 16 degrees or more would retry what just failed
    from affineformer.commands.reconstruct import RETRY_INIT_ANGLE

    assert RETRY_INIT_ANGLE == 4.0 and args.retry_init_angle == RETRY_INIT_ANGLE
    # the first mapping starts at COLMAP's 16 degrees with COLMAP's 2 local rounds; where it starts at
    # the retry's angle or below, the default retry would repeat it and is off
    from affineformer.commands.reconstruct import INIT_ANGLE, LOCAL_BA_REFINEMENTS

    assert (INIT_ANGLE, LOCAL_BA_REFINEMENTS) == (16.0, 2)
    assert (args.init_angle, args.local_ba_refinements) == (INIT_ANGLE, LOCAL_BA_REFINEMENTS)
    ns = cli.build_parser().parse_args(["reconstruct", "a", "b", "--init-angle", "4"])
    settle_options(ns)
    assert ns.retry_init_angle == 0.0
    ns = cli.build_parser().parse_args(["reconstruct", "a", "b", "--init-angle", "8"])
    settle_options(ns)
    assert ns.retry_init_angle == RETRY_INIT_ANGLE
    settle_options(cli.build_parser().parse_args(["reconstruct", "a", "b", "--retry-init-angle", "0"]))
    for bad in ("-1", "16"):
        ns = cli.build_parser().parse_args(["reconstruct", "a", "b", "--retry-init-angle", bad])
        with pytest.raises(UserError, match="--retry-init-angle"):
            settle_options(ns)
    # rounds 11 and 16: the final filter of the refined tracks, a default since round 16; it needs the
    # refinement and a bound within --max-error, and the default applies where both hold
    from affineformer.commands.reconstruct import FINAL_MAX_ERROR, FINAL_PASSES, FINAL_ROBUST

    assert (FINAL_MAX_ERROR, FINAL_PASSES, FINAL_ROBUST) == (0.3, 3, ("cauchy", 0.25))  # round 16
    assert args.final_max_error is None and args.final_robust is None  # resolved in settle_options
    ns = cli.build_parser().parse_args(["reconstruct", "a", "b"])
    settle_options(ns)
    assert (ns.final_max_error, ns.final_passes, ns.final_robust) == (FINAL_MAX_ERROR, FINAL_PASSES,
                                                                      FINAL_ROBUST)
    settle_options(ns)  # a second look changes nothing
    assert (ns.final_max_error, ns.final_robust) == (FINAL_MAX_ERROR, FINAL_ROBUST)
    for off in (["--refine-tracks", "0"], ["--max-error", "0.25"], ["--final-max-error", "0"]):
        ns = cli.build_parser().parse_args(["reconstruct", "a", "b", *off])
        settle_options(ns)  # no refinement, a tighter --max-error, or asked: no filter, and no error
        assert ns.final_max_error == 0.0
        assert ns.final_robust == (() if off[0] == "--refine-tracks" else FINAL_ROBUST)
    assert args.camera_params is None  # estimated unless given; F,CX,CY means no distortion
    given = cli.build_parser().parse_args(["reconstruct", "a", "b", "--camera-params", "500,320,240"])
    assert given.camera_params == (500.0, 320.0, 240.0, 0.0)
    for bad in ("500,320", "0,320,240", "a,b,c", "500,320,240,0,1"):
        with pytest.raises(SystemExit):
            cli.build_parser().parse_args(["reconstruct", "a", "b", "--camera-params", bad])
    assert args.final_passes == FINAL_PASSES  # rounds 13 and 16
    from affineformer.commands.reconstruct import MAP_PRIOR_INTRINSICS

    assert MAP_PRIOR_INTRINSICS is False and args.map_prior_intrinsics is MAP_PRIOR_INTRINSICS  # round 14
    from affineformer.commands.reconstruct import COLLAPSED_SHARE

    assert COLLAPSED_SHARE == 0.03 and args.retry_collapsed == COLLAPSED_SHARE  # the collapse retry
    given = cli.build_parser().parse_args(["reconstruct", "a", "b", "--final-robust", "huber:0.5"])
    assert given.final_robust == ("huber", 0.5)
    given = cli.build_parser().parse_args(["reconstruct", "a", "b", "--final-robust", "off"])
    settle_options(given)
    assert given.final_robust == () and given.final_max_error == FINAL_MAX_ERROR
    for bad in ("cauchy", "tukey:0.5", "cauchy:0", "cauchy:x"):
        with pytest.raises(SystemExit):
            cli.build_parser().parse_args(["reconstruct", "a", "b", "--final-robust", bad])
    ns = cli.build_parser().parse_args(
        ["reconstruct", "a", "b", "--final-robust", "huber:1", "--refine-tracks", "0"])
    with pytest.raises(UserError, match="--final-robust"):
        settle_options(ns)
    ns = cli.build_parser().parse_args(["reconstruct", "a", "b", "--retry-collapsed", "1.5"])
    with pytest.raises(UserError, match="--retry-collapsed"):
        settle_options(ns)
    for bad in (["--final-max-error", "1.5"], ["--final-max-error", "-0.5"],
                ["--final-max-error", "0.5", "--refine-tracks", "0"], ["--final-passes", "0"]):
        ns = cli.build_parser().parse_args(["reconstruct", "a", "b", *bad])
        with pytest.raises(UserError, match="--final-(max-error|passes)"):
            settle_options(ns)
    for flag, bad in (("--ba-tolerance", "-1e-6"), ("--global-ba-refinements", "0"),
                      ("--tracks-per-view", "-1"), ("--retry-partial", "1.5"),
                      ("--global-filter-error", "-1"), ("--map-share", "0"), ("--map-share", "1.5")):
        ns = cli.build_parser().parse_args(["reconstruct", "a", "b", f"{flag}={bad}"])
        with pytest.raises(UserError, match=flag):
            settle_options(ns)
    with pytest.raises(SystemExit):  # the parser refuses an unknown mapper
        cli.build_parser().parse_args(["reconstruct", "a", "b", "--mapper", "hierarchical"])
    # --map-share acts on the incremental mapper only: with the global one it is refused, not ignored
    ns = cli.build_parser().parse_args(["reconstruct", "a", "b", "--mapper", "global", "--map-share", "0.5"])
    with pytest.raises(UserError, match="--map-share applies to the incremental mapper"):
        settle_options(ns)
    settle_options(cli.build_parser().parse_args(["reconstruct", "a", "b", "--mapper", "global"]))


def _max_observation_error(model_dir) -> float:
    """The largest reprojection error (px) of any observation in the COLMAP model at ``model_dir``."""
    pycolmap = import_pycolmap()
    rec = pycolmap.Reconstruction(str(model_dir))
    worst = 0.0
    for point in rec.points3D.values():
        for el in point.track.elements:
            image = rec.images[el.image_id]
            uv = image.project_point(point.xyz)
            worst = max(worst, float(np.linalg.norm(uv - image.points2D[el.point2D_idx].xy)))
    return worst


def test_max_error_bounds_what_the_model_keeps(tmp_path):
    """``reconstruct --max-error`` (docs/design.md "SfM defaults", round 3): exact box correspondences
    with one match in eight moved by 2.5 px in the second image. COLMAP's 4 px bounds keep such
    observations in the model; with 1 px no observation of the model is off by more than 1 px, and
    the cameras are still all registered."""
    images = tmp_path / "images"
    images.mkdir()
    names, cams, faces = render_scene(images, n_views=4)
    rng = np.random.default_rng(0)
    truth = {}
    for i in range(4):
        for j in range(i + 1, 4):
            kp0, kp1 = ground_truth_matches(cams, faces, i, j)
            moved = np.arange(len(kp1)) % 8 == 0
            angle = rng.uniform(0, 2 * np.pi, len(kp1))
            kp1 = kp1 + moved[:, None] * 2.5 * np.stack([np.cos(angle), np.sin(angle)], axis=1)
            truth[(names[i], names[j])] = (kp0, kp1.astype(np.float32))

    def gt(a, b):
        kp0, kp1 = truth[(a, b)]
        return kp0, kp1, np.ones(len(kp0), np.float32)

    pairs = make_pairs(names, "exhaustive")
    worst = {}
    for bound in (4.0, 1.0):
        out = tmp_path / f"out{bound:g}"
        match_pairs(pairs, gt, out / "matches", "gt", progress=False)
        _, _, summary = reconstruct_from_cache(
            pairs, images, out, "gt", camera_mode="single", max_error=bound
        )
        assert summary.num_registered == 4
        worst[bound] = _max_observation_error(out / "sparse" / "0")
    assert worst[4.0] > 1.5  # the moved matches are in the model with COLMAP's bounds
    assert worst[1.0] <= 1.0 + 1e-3


def test_mapping_options_default_to_colmaps_bounds():
    """At 4 px :func:`mapping_options` is COLMAP's own pipeline (seeded); other values move every
    bound together, absolute pose at 3x."""
    from affineformer.sfm.database import mapping_options

    pycolmap = import_pycolmap()
    ours, colmap = mapping_options(4.0), pycolmap.IncrementalPipelineOptions()
    for group in ("mapper", "triangulation"):
        a, b = ({k: v for k, v in getattr(o, group).todict().items() if k != "random_seed"}
                for o in (ours, colmap))
        assert a == b
    tight = mapping_options(1.5)
    assert tight.mapper.filter_max_reproj_error == tight.mapper.init_max_error == 1.5
    assert tight.triangulation.merge_max_reproj_error == tight.triangulation.complete_max_reproj_error == 1.5
    assert tight.mapper.abs_pose_max_error == 4.5
    assert ours.ba_global_frames_ratio == colmap.ba_global_frames_ratio  # COLMAP's 1.1
    assert ours.ba_global_points_ratio == colmap.ba_global_points_ratio
    fewer = mapping_options(1.0, global_ba_growth=2.0)
    assert fewer.ba_global_frames_ratio == fewer.ba_global_points_ratio == 2.0
