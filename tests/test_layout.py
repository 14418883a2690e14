"""The package's layout is a contract: the network (affineformer.model) is Fig. 2 and nothing else, and
moving things around did not change what a user gets on the bundled sample pair."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np

from affineformer.cli import main
from affineformer.geometry import homography_transfer_error

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "affineformer"
ASSETS = PACKAGE / "assets"
#: What a file of the network may import from the rest of the package: small shared pure helpers.
SHARED = {"affineformer.geometry", "affineformer.errors", "affineformer.options"}  # options: ranges only


def _imports(path: Path) -> set[str]:
    """Absolute names of every module ``path`` imports (relative imports resolved)."""
    package = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts[:-1])
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            name = ".".join(p for p in (base, node.module or "") if p)
            out.add(name)
            if node.module is None:  # from . import x
                out |= {f"{name}.{a.name}" for a in node.names}
    return out


def test_the_network_imports_no_numpy_opencv_or_the_rest_of_the_package():
    files = sorted((PACKAGE / "model").glob("*.py"))
    assert {f.stem for f in files} >= {
        "backbone", "position_encoding", "attention", "flow", "affine_field", "local_attention", "fusion",
        "transformer", "matching", "refinement", "affineformer", "config",
    }
    for f in files:
        for name in _imports(f):
            top = name.split(".")[0]
            assert top not in ("cv2", "numpy", "kornia", "scipy"), f"{f.name} imports {name}"
            if top == "affineformer":
                assert name.startswith("affineformer.model") or name in SHARED, f"{f.name} imports {name}"


def test_training_imports_the_network_never_the_reverse():
    training = {n for f in (PACKAGE / "training").glob("*.py") for n in _imports(f)}
    assert "affineformer.model" in training
    for f in (PACKAGE / "model").glob("*.py"):
        assert not any(n.startswith(("affineformer.training", "affineformer.inference")) for n in _imports(f))


def test_sample_pair_gives_the_same_matches_as_before_the_move(tmp_path):
    """``affineformer match`` on the bundled pair with the shipped weights and defaults in fp32, pinned.
    The stage-7 file (threshold 0.01) gave 2573 matches, 2559 within 3 px of the pair's homography,
    before and after the network moved into affineformer.model and the prewarp into the matcher layer;
    v2 (threshold 0.02, docs/weights.md) gave 2566 and 2561; with its confidence floor 0.8 (round 15 of
    docs/design.md "Real footage in training") 2510 and 2509; stage 17 (threshold 0.05, its refitted
    calibration, docs/weights.md) gives 2580 and 2579."""
    out = tmp_path / "m.npz"
    pair = [str(ASSETS / "sample0.jpg"), str(ASSETS / "sample1.jpg")]
    assert main(["match", *pair, "-o", str(out), "--device", "cpu", "--precision", "fp32"]) == 0
    res = np.load(out)
    k0, k1 = res["keypoints0"].astype(np.float64), res["keypoints1"].astype(np.float64)
    err = homography_transfer_error(np.loadtxt(ASSETS / "sample_H_0to1.txt"), k0, k1)
    assert len(k0) == 2580
    assert int(np.sum(err < 3)) == 2579


def test_public_names_stay_where_users_import_them():
    import affineformer
    from affineformer.inference.matcher import Matcher, MatchResult
    from affineformer.model import AffineFormer
    from affineformer.weights import build_model

    assert affineformer.Matcher is Matcher and affineformer.MatchResult is MatchResult
    assert affineformer.build_model is build_model
    net = affineformer.build_model("light", weights=None)
    assert isinstance(net, AffineFormer) and not net.training
