"""The ``match`` and ``reconstruct`` commands: exit codes, one-line errors, no partial files."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from affineformer.cli import main

# seeded random weights, every mutual nearest neighbour kept: fast and repeatable
FAST = ["--weights", "none", "--threshold", "0", "--device", "cpu"]


def texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for s in (2, 4, 8, 16, 32):
        img += cv2.resize(rng.random((max(2, h // s), max(2, w // s))).astype(np.float32), (w, h))
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


@pytest.fixture
def images(tmp_path):
    return warped_pair(tmp_path, 96, 128, shift=(3.0, -2.0), names=("a.png", "b.jpg"))


def warped_pair(folder, h: int, w: int, shift: tuple[float, float], names: tuple[str, str]):
    """A texture and its copy under a small rotation-shear and ``shift`` (px), written into ``folder``."""
    img0 = texture(h, w, 0)
    H = np.array([[1.0, 0.02, shift[0]], [-0.02, 1.0, shift[1]], [0, 0, 1]])
    a, b = folder / names[0], folder / names[1]
    cv2.imwrite(str(a), img0)
    cv2.imwrite(str(b), cv2.warpPerspective(img0, H, (w, h)))
    return a, b


def assert_one_line_error(capsys, *needles: str) -> None:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ") and "Traceback" not in err
    for needle in needles:
        assert needle in lines[0]


def run_match(a, b, out, *extra) -> int:
    return main(["match", str(a), str(b), "--output", str(out), *FAST, *extra])


def test_bad_inputs_exit_2_without_output(tmp_path, images, capsys):
    a, b = images
    out = tmp_path / "m.npz"
    (tmp_path / "notes.png").write_text("not an image at all")
    ok, buf = cv2.imencode(".jpg", texture(96, 128, 1))
    (tmp_path / "cut.jpg").write_bytes(buf.tobytes()[: len(buf) // 3])
    cv2.imwrite(str(tmp_path / "tiny.png"), np.zeros((6, 40), np.uint8))
    cases = [
        ([tmp_path / "missing.png", b], ("missing.png", "not found")),
        ([tmp_path / "notes.png", b], ("notes.png",)),
        ([a, tmp_path / "cut.jpg"], ("cut.jpg",)),
        ([a, tmp_path / "tiny.png"], ("tiny.png", "40x6")),
    ]
    for (x, y), needles in cases:
        assert run_match(x, y, out) == 2
        assert_one_line_error(capsys, *needles)
    assert run_match(a, b, tmp_path / "nowhere" / "m.npz") == 2
    assert_one_line_error(capsys, "output folder does not exist")
    assert run_match(a, b, out, "--plot", str(tmp_path / "m.xyz")) == 2
    assert_one_line_error(capsys, "m.xyz")
    assert run_match(a, b, out, "--device", "nonsense") == 2
    assert_one_line_error(capsys, "nonsense")
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "a.png",
        "b.jpg",
        "cut.jpg",
        "notes.png",
        "tiny.png",
    ]


def test_corrupt_weights_file(tmp_path, images, capsys):
    a, b = images
    weights = tmp_path / "broken.safetensors"
    weights.write_bytes(b"\x00\x01garbage" * 50)
    out = tmp_path / "m.npz"
    assert main(["match", str(a), str(b), "--output", str(out), "--weights", str(weights)]) == 2
    assert_one_line_error(capsys, "broken.safetensors")
    assert not out.exists()
    assert main(["match", str(a), str(b), "--output", str(out), "--weights", str(tmp_path / "none.pt")]) == 2
    assert_one_line_error(capsys, "none.pt")


def test_16bit_and_rgba_accepted_and_repeatable(tmp_path, images, capsys):
    a, _ = images
    base = cv2.imread(str(a), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(tmp_path / "g16.png"), base.astype(np.uint16) * 257)  # same image in 16 bit
    rgba = np.dstack([base, base, base, np.full_like(base, 128)])
    cv2.imwrite(str(tmp_path / "rgba.png"), rgba)
    out1, out2 = tmp_path / "one.npz", tmp_path / "two.npz"
    assert run_match(tmp_path / "g16.png", tmp_path / "rgba.png", out1) == 0
    line = capsys.readouterr().out.strip().splitlines()
    assert len(line) == 1 and "matches in" in line[0] and "one.npz" in line[0]
    assert run_match(tmp_path / "g16.png", tmp_path / "rgba.png", out2) == 0
    with np.load(out1) as z1, np.load(out2) as z2:
        assert sorted(z1.files) == ["confidence", "keypoints0", "keypoints1"]
        k = len(z1["confidence"])
        assert k > 0 and z1["keypoints0"].shape == (k, 2) and z1["keypoints1"].shape == (k, 2)
        for key in z1.files:
            np.testing.assert_array_equal(z1[key], z2[key])
    # the 16-bit copy and the 8-bit original are the same image: same matches
    assert run_match(a, tmp_path / "rgba.png", tmp_path / "three.npz") == 0
    with np.load(out1) as z1, np.load(tmp_path / "three.npz") as z3:
        np.testing.assert_array_equal(z1["keypoints1"], z3["keypoints1"])


def test_geometry_and_plots(tmp_path, images, capsys):
    a, b = images
    out = tmp_path / "m.npz"
    code = run_match(
        a,
        b,
        out,
        "--geometry",
        "homography",
        "--plot",
        str(tmp_path / "m.png"),
        "--plot-affine",
        str(tmp_path / "aff.png"),
    )
    assert code == 0
    assert "homography inliers" in capsys.readouterr().out
    with np.load(out) as z:
        assert z["inliers"].dtype == bool and z["inliers"].shape == z["confidence"].shape
        assert z["matrix"].shape == (3, 3)
    for name in ("m.png", "aff.png"):
        assert cv2.imread(str(tmp_path / name)) is not None
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_help_has_examples(capsys):
    for command in ("match", "reconstruct"):
        with pytest.raises(SystemExit) as exc:
            main([command, "--help"])
        assert exc.value.code == 0
        assert f"affineformer {command} " in capsys.readouterr().out


def test_reconstruct_bad_input(tmp_path, capsys):
    assert main(["reconstruct", str(tmp_path / "nope"), str(tmp_path / "out")]) == 2
    assert_one_line_error(capsys, "image folder not found")
    (tmp_path / "imgs").mkdir()
    cv2.imwrite(str(tmp_path / "imgs" / "only.png"), texture(32, 32))
    assert main(["reconstruct", str(tmp_path / "imgs"), str(tmp_path / "out")]) == 2
    assert_one_line_error(capsys, "at least 2 images")
    cv2.imwrite(str(tmp_path / "imgs" / "two.png"), texture(32, 32, 1))
    assert main(["reconstruct", str(tmp_path / "imgs"), str(tmp_path / "out"), "--shard", "3/3"]) == 2
    assert_one_line_error(capsys, "--shard")
    assert main(["reconstruct", str(tmp_path / "imgs"), str(tmp_path / "out"), "--max-error", "0"]) == 2
    assert_one_line_error(capsys, "--max-error")
    argv = ["reconstruct", str(tmp_path / "imgs"), str(tmp_path / "out"), "--global-ba-growth", "1"]
    assert main(argv) == 2
    assert_one_line_error(capsys, "--global-ba-growth")
    argv = ["reconstruct", str(tmp_path / "imgs"), str(tmp_path / "out"), "--no-extend-tracks",
            "--extend-views", "2"]
    assert main(argv) == 2
    assert_one_line_error(capsys, "--extend-views")
    assert main(["reconstruct", str(tmp_path / "imgs"), str(tmp_path / "out"), "--extend-views", "-1"]) == 2
    assert_one_line_error(capsys, "--extend-views")
    argv = ["reconstruct", str(tmp_path / "imgs"), str(tmp_path / "out"), "--retry-init-angle", "16"]
    assert main(argv) == 2
    assert_one_line_error(capsys, "--retry-init-angle")
    argv = ["reconstruct", str(tmp_path / "imgs"), str(tmp_path / "out"), "--init-angle", "4",
            "--retry-init-angle", "5"]
    assert main(argv) == 2
    assert_one_line_error(capsys, "--retry-init-angle")
    for bad in (["--init-angle", "0"], ["--local-ba-refinements", "0"]):
        assert main(["reconstruct", str(tmp_path / "imgs"), str(tmp_path / "out"), *bad]) == 2
        assert_one_line_error(capsys, bad[0])
    assert main(["reconstruct", str(tmp_path / "imgs"), str(tmp_path / "out"), "--refine-passes", "-1"]) == 2
    assert_one_line_error(capsys, "--refine-passes")
    argv = ["reconstruct", str(tmp_path / "imgs"), str(tmp_path / "out"), "--refine-tracks", "0",
            "--refine-passes", "2"]
    assert main(argv) == 2
    assert_one_line_error(capsys, "--refine-passes")
    assert main(["reconstruct", str(tmp_path / "imgs"), str(tmp_path / "out"), "--merge", *FAST]) == 2
    assert_one_line_error(capsys, "not matched yet")


def shifted_views(folder, n: int, seed: int, step_x: float):
    """``n`` views ``v0.png``... of one 96x128 texture, view k shifted by ``(step_x k, 2 k)`` pixels, in a
    new ``folder``, which is returned."""
    folder.mkdir()
    base = texture(96, 128, seed)
    for k in range(n):
        shift = np.array([[1.0, 0, step_x * k], [0, 1.0, 2.0 * k]])
        cv2.imwrite(str(folder / f"v{k}.png"), cv2.warpAffine(base, shift, (128, 96)))
    return folder


def test_reconstruct_matches_in_two_processes_as_in_one(tmp_path, capsys):
    """``--jobs 2``: two worker processes with the real network cache the same matches as one process
    (same pairs, same matched cells, confidences equal up to rounding), and the summary line says how
    they ran."""
    imgs = shifted_views(tmp_path / "imgs", 4, seed=5, step_x=3.0)
    runs = {}
    for jobs in ("1", "2"):
        out = tmp_path / f"out{jobs}"
        argv = ["reconstruct", str(imgs), str(out), *FAST, "--quiet", "--shard", "0/1", "--jobs", jobs]
        assert main(argv) == 0
        line = capsys.readouterr().out.splitlines()[0]
        assert "matched 6 pair(s), 0 already cached" in line
        assert ("in 2 processes of" in line) == (jobs == "2")
        runs[jobs] = sorted((out / "matches").glob("*.npz"))
    assert [f.name for f in runs["1"]] == [f.name for f in runs["2"]] and len(runs["1"]) == 6
    total = 0
    for f, g in zip(runs["1"], runs["2"], strict=True):
        with np.load(f) as a, np.load(g) as b:
            # one process runs with both torch threads, each worker with one: parallel reductions
            # (the dual softmax's sums, in bf16 on this CPU) round differently with the thread count,
            # so the values agree to bf16's rounding, not to the bit (seen: 1 % in confidence)
            assert a["confidence"].shape == b["confidence"].shape
            for k in ("keypoints0", "keypoints1"):
                np.testing.assert_allclose(a[k], b[k], atol=0.05)
            np.testing.assert_allclose(a["confidence"], b["confidence"], rtol=0.03, atol=1e-7)
            total += len(a["confidence"])
    assert total > 100  # random weights at threshold 0: matches to compare
    assert main(["reconstruct", str(imgs), str(tmp_path / "o"), "--jobs", "-1"]) == 2
    assert_one_line_error(capsys, "--jobs must be at least 0")


def test_reconstruct_prints_a_weights_caveat_once_with_two_matching_processes(tmp_path, capfd):
    """Each of ``--jobs 2``'s workers builds its own matcher; only the first prints the weights file's
    caveat, so a command shows the note once (it showed it once per process, interleaved)."""
    from affineformer import build_model
    from affineformer.weights import save_weights, set_caveat

    weights = save_weights(build_model("light", weights=None), tmp_path / "w.safetensors")
    set_caveat(weights, "an early training stage")
    imgs = shifted_views(tmp_path / "imgs", 4, seed=5, step_x=3.0)
    argv = ["reconstruct", str(imgs), str(tmp_path / "out"), *FAST, "--weights", str(weights), "--quiet",
            "--shard", "0/1", "--jobs", "2"]
    assert main(argv) == 0
    out, err = capfd.readouterr()  # the workers' stderr too
    assert "matched 6 pair(s), 0 already cached" in out and "in 2 processes of" in out
    assert err.count("w.safetensors: an early training stage") == 1, err


def test_reconstruct_shards_resume_and_database(tmp_path, capsys):
    from affineformer.sfm.database import import_pycolmap

    imgs = shifted_views(tmp_path / "imgs", 3, seed=3, step_x=4.0)
    out = tmp_path / "out"
    # random weights give uncalibrated low scores: no confidence floor (reconstruct's default is 0.8)
    common = [
        "reconstruct", str(imgs), str(out), *FAST, "--quiet", "--min-matches", "4", "--min-confidence", "0",
    ]
    assert main([*common, "--shard", "0/2"]) == 0
    assert "shard 0/2: matched 2 pair(s), 0 already cached" in capsys.readouterr().out
    assert len(list((out / "matches").glob("*.npz"))) == 2  # pairs 0 and 2 of 3
    assert main([*common, "--merge"]) == 2  # pair 1 still missing
    assert_one_line_error(capsys, "1 pair(s) not matched yet")
    assert main([*common, "--shard", "1/2"]) == 0
    assert "matched 1 pair(s)" in capsys.readouterr().out
    code = main([*common, "--merge"])
    # mapping may fail with random weights (planar, near-identity matches); the database must be right
    assert code in (0, 1)
    assert "3 images" in capsys.readouterr().out
    pycolmap = import_pycolmap()
    db = pycolmap.Database.open(str(out / "database.db"))
    try:
        assert db.num_images() == 3 and db.num_matched_image_pairs() == 3
        assert all(db.num_keypoints_for_image(i.image_id) > 0 for i in db.read_all_images())
    finally:
        db.close()
    assert (out / "pairs.txt").read_text().split("\n")[:3] == [
        "v0.png v1.png",
        "v0.png v2.png",
        "v1.png v2.png",
    ]
    # a full run now finds every pair cached and matches nothing; its hloc export holds the matches
    # the database holds
    assert main([*common, "--export-hloc", str(tmp_path / "hloc")]) in (0, 1)
    assert "matched 0 pair(s), 3 already cached" in capsys.readouterr().out
    from affineformer.sfm.hloc_io import read_hloc

    pairs = [("v0.png", "v1.png"), ("v0.png", "v2.png"), ("v1.png", "v2.png")]
    hloc = read_hloc(tmp_path / "hloc" / "features.h5", tmp_path / "hloc" / "matches.h5", pairs)
    db = pycolmap.Database.open(str(out / "database.db"))
    try:
        ids = {i.name: i.image_id for i in db.read_all_images()}
        for a, b in pairs:
            assert len(db.read_matches(ids[a], ids[b])) == len(hloc.matches[(a, b)]) > 0
            assert db.num_keypoints_for_image(ids[a]) == len(hloc.keypoints[a])
    finally:
        db.close()
    # --min-confidence applies to the cached matches when they are read: the same cache, no new
    # matching, and the database holds only the matches at or above the floor
    from affineformer.cli import build_parser
    from affineformer.commands.reconstruct import matcher_settings
    from affineformer.sfm.pipeline import cache_path, confident, load_pair

    parsed = build_parser().parse_args(common)
    parsed.min_verified = 0  # as reconstruct sets it
    settings = matcher_settings(parsed)
    cached = [load_pair(cache_path(out / "matches", p, settings), p, settings) for p in pairs]
    floor = float(np.median(np.concatenate([pm.confidence for pm in cached])))
    expected = [len(confident(pm, floor).confidence) for pm in cached]
    assert 0 < sum(expected) < sum(len(pm.confidence) for pm in cached)
    assert main([*common, "--merge", "--min-confidence", f"{floor}"]) in (0, 1)
    db = pycolmap.Database.open(str(out / "database.db"))
    try:
        ids = {i.name: i.image_id for i in db.read_all_images()}
        got = [len(db.read_matches(ids[a], ids[b])) if (a in ids and b in ids) else 0 for a, b in pairs]
    finally:
        db.close()
    # one-to-one merging may drop a few more; never keeps a match below the floor
    assert all(g <= e for g, e in zip(got, expected, strict=True)) and sum(got) > 0
    # the options that act after matching map again without matching again (README "Reconstruction")
    after = ["--global-ba-growth", "1.5", "--no-extend-tracks", "--quantum", "2", "--max-error", "2",
             "--refine-passes", "2", "--retry-init-angle", "2", "--final-max-error", "1.5",
             "--final-passes", "2", "--map-prior-intrinsics", "--retry-collapsed", "0.5",
             "--final-robust", "cauchy:0.5", "--ba-tolerance", "0", "--global-ba-refinements", "5",
             "--map-share", "0.5", "--ba-strategy", "lm", "--ba-gauge", "two-cameras",
             "--init-angle", "8", "--local-ba-refinements", "1"]
    capsys.readouterr()
    assert main([*common, *after]) in (0, 1)
    printed = capsys.readouterr().out
    assert "matched 0 pair(s), 3 already cached" in printed
    # and the global mapper, from the same cache
    again = ["--mapper", "global", "--tracks-per-view", "500", "--retry-partial", "0.5",
             "--global-filter-error", "2"]
    assert main([*common, *again]) in (0, 1)
    assert "matched 0 pair(s), 3 already cached" in capsys.readouterr().out


def test_prewarp_option(tmp_path, images, capsys):
    """``--prewarp`` reaches the matcher (a mode runs, an unknown one is refused by the parser)."""
    a, b = images
    out = tmp_path / "m.npz"
    assert run_match(a, b, out, "--prewarp", "homography") == 0 and out.is_file()
    with pytest.raises(SystemExit) as exc:
        run_match(a, b, tmp_path / "n.npz", "--prewarp", "projective")
    assert exc.value.code == 2 and "invalid choice: 'projective'" in capsys.readouterr().err
    assert not (tmp_path / "n.npz").exists()


@pytest.mark.parametrize(
    ("exc", "code", "start"),
    [
        (RuntimeError("shape mismatch in a kernel"), 1, "internal error: RuntimeError: shape mismatch"),
        (PermissionError(13, "Permission denied", "/root/o.npz"), 2, "error: Permission denied: /root/o.npz"),
        (OSError(28, "No space left on device"), 2, "error: No space left on device"),
        (MemoryError(), 2, "error: out of memory"),
    ],
)
def test_every_failure_is_one_line(monkeypatch, capsys, exc, code, start):
    """Beyond UserError: what a user can cause gets ``error: ...`` and exit 2, a bug one
    ``internal error`` line and exit 1; never a traceback unless ``--debug`` asks for it."""
    from affineformer.commands import match

    def boom(args):
        raise exc

    real = match.register

    def register(sub):
        real(sub)
        sub.choices["match"].set_defaults(func=boom)

    monkeypatch.setattr(match, "register", register)
    assert main(["match", "a.png", "b.png", "-o", "x.npz"]) == code
    err = capsys.readouterr().err
    assert err.startswith(start) and err.count("\n") == 1 and "Traceback" not in err
    if code == 1:
        with pytest.raises(RuntimeError, match="shape mismatch"):
            main(["--debug", "match", "a.png", "b.png", "-o", "x.npz"])


def test_variant_follows_the_weights_file(tmp_path, capsys):
    """``--variant`` left out: a full file builds the full network (a light network would not load
    it); named and contradicting the file: the architecture error, one line."""
    from affineformer.weights import choose_variant, default_weights_path

    # a pair large enough that the full file's overlap check (80 verified matches) passes it: the
    # fixture's 96x128 pair has 192 coarse cells, too few at the full file's 0.1 threshold
    a, b = warped_pair(tmp_path, 240, 320, shift=(6.0, -4.0), names=("big0.png", "big1.png"))
    full = default_weights_path("full")
    assert choose_variant(None, full) == "full"
    assert choose_variant(None, default_weights_path("light")) == "light"
    assert choose_variant(None, "default") == choose_variant(None, None) == "light"
    assert choose_variant("full", "default") == "full"
    out = tmp_path / "m.npz"
    argv = ["match", str(a), str(b), "--output", str(out), "--weights", str(full), "--device", "cpu"]
    assert main(argv) == 0
    assert "matches in" in capsys.readouterr().out
    with np.load(out) as z:
        assert len(z["confidence"]) > 80  # the check kept the pair
    out.unlink()
    assert main([*argv, "--variant", "light"]) == 2
    assert_one_line_error(capsys, "another architecture")
    assert not out.exists()
    # the evaluation's matchers (and the benchmark scripts that build them) follow the file the same way
    from affineformer.methods import build_method

    assert build_method("affineformer", weights=str(full), device="cpu").variant == "full"
    assert build_method("affineformer", device="cpu").variant == "light"
