"""ONNX export and the ONNX Runtime backend (affineformer.inference.onnx_backend): the exported shipped
light network gives PyTorch's coarse matches and keypoints within 0.05 px (fp32) on the sample pair, at
two other sizes (the two images of a pair differing in size too), and with a prewarp; a pair with
nothing to match gives zero matches; the metadata carries the weights' defaults; bad files give one
line."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

from affineformer import Matcher  # noqa: E402
from affineformer.cli import main  # noqa: E402
from affineformer.errors import UserError  # noqa: E402
from affineformer.inference.matcher import _stack  # noqa: E402
from affineformer.inference.onnx_backend import export_onnx, read_metadata  # noqa: E402
from affineformer.weights import default_weights_path, read_inference_defaults  # noqa: E402
from test_layout import ASSETS  # noqa: E402

#: keypoint agreement bound of the issue (fp32 on both sides)
TOL_PX = 0.05


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The shipped light weights exported through the CLI (``affineformer export onnx``)."""
    path = tmp_path_factory.mktemp("onnx") / "light.onnx"
    assert main(["export", "onnx", "--variant", "light", "--output", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def matchers(exported):
    torch_m = Matcher("light", precision="fp32", prewarp="none", max_size=0)
    onnx_m = Matcher(backend="onnxruntime", onnx=exported, prewarp="none", max_size=0)
    return torch_m, onnx_m


@pytest.fixture(scope="module")
def sample():
    a = cv2.imread(str(ASSETS / "sample0.jpg"), cv2.IMREAD_GRAYSCALE)
    b = cv2.imread(str(ASSETS / "sample1.jpg"), cv2.IMREAD_GRAYSCALE)
    return a.astype(np.float32) / 255.0, b.astype(np.float32) / 255.0


def _network_outputs(network, im0: np.ndarray, im1: np.ndarray) -> dict:
    import torch

    with torch.inference_mode():
        out = network(_stack([im0], [im1], "cpu"))
    return {k: out[k].float().numpy() for k in ("keypoints0", "keypoints1", "confidence")}


def _compare(a: dict, b: dict) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Share of ``a``'s coarse matches (keypoints0) that ``b`` has; over the shared ones the
    keypoints1 gaps (px), the confidence gaps and ``a``'s confidences."""
    from scipy.spatial import cKDTree

    # a match is shared when b has one whose keypoints0 lies within TOL_PX: without a prewarp the
    # keypoints0 are cell centres and agree exactly; after one they are mapped back from the warped
    # frame by a homography fitted to each runtime's first pass, and a first pass that differs by one
    # match at the threshold (stage 17: a score of 0.05006 against the threshold 0.05) moves them by a
    # few 1e-3 px, enough to split keys rounded to 0.01 px
    k0a, k0b = (np.asarray(x["keypoints0"], np.float64) for x in (a, b))
    dist, nearest = cKDTree(k0b).query(k0a)
    ia = np.flatnonzero(dist < TOL_PX)
    ib = nearest[ia]
    assert len(np.unique(ib)) == len(ib)  # one-to-one: coarse cells are 8 px apart
    share = len(ia) / max(len(k0a), len(k0b))
    gap = np.abs(a["keypoints1"][ia] - b["keypoints1"][ib]).max(axis=1)
    conf_gap = np.abs(a["confidence"][ia] - b["confidence"][ib])
    return share, gap, conf_gap, a["confidence"][ia]


def test_exported_graph_reproduces_pytorch_on_the_sample_pair(matchers, sample):
    torch_m, onnx_m = matchers
    ref = _network_outputs(torch_m.model, *sample)
    got = _network_outputs(onnx_m.model, *sample)
    assert len(ref["keypoints0"]) > 300  # the refinement path ran on many matches
    # the dual-softmax products differ by reduction order between the runtimes: 4e-3 at most with the
    # v2 weights, 6.1e-3 with stage 17's; the bound of the other size comparisons here
    bound = 1e-2
    # the same coarse matches, in the same order, except a match whose score lies within that bound of
    # the threshold (stage 17 has one on this pair, 0.05006 against 0.05, which only PyTorch keeps)
    threshold = torch_m.model.config.match_threshold
    sets = [{tuple(p) for p in x["keypoints0"]} for x in (ref, got)]
    keep_ref, keep_got = (np.array([tuple(p) in other for p in x["keypoints0"]])
                          for x, other in ((ref, sets[1]), (got, sets[0])))
    for x, keep in ((ref, keep_ref), (got, keep_got)):
        alone = x["confidence"][~keep]
        assert np.all(np.abs(alone - threshold) < bound) and len(alone) <= 2, alone
    np.testing.assert_array_equal(got["keypoints0"][keep_got], ref["keypoints0"][keep_ref])
    assert np.abs(got["keypoints1"][keep_got] - ref["keypoints1"][keep_ref]).max() < TOL_PX
    assert np.abs(got["confidence"][keep_got] - ref["confidence"][keep_ref]).max() < bound


@pytest.mark.parametrize(
    "size0, size1", [((320, 240), (416, 320)), ((512, 384), (480, 352))], ids=["small", "mixed"]
)
def test_dynamic_sizes(matchers, sample, size0, size1):
    """Two other sizes, the images of a pair differing in size, sides not multiples of 32 (padded and
    masked by the backend). Scores differ by up to a few 1e-3 (the graph's plain dual softmax against
    eager inference's chunked, in-place one; up to 8e-3 with the v2 weights' sharper scores), so a few
    matches at the threshold may flip (98.8 % shared at the small size with v2), and a low-score match
    whose row has two near-equal columns may pick the other target cell."""
    torch_m, onnx_m = matchers
    im0 = cv2.resize(sample[0], size0, interpolation=cv2.INTER_AREA)
    im1 = cv2.resize(sample[1], size1, interpolation=cv2.INTER_AREA)
    ref = _network_outputs(torch_m.model, im0, im1)
    got = _network_outputs(onnx_m.model, im0, im1)
    assert len(ref["keypoints0"]) > 100
    share, gap, conf_gap, conf = _compare(ref, got)
    assert share >= 0.98
    assert (gap < TOL_PX).mean() >= 0.99 and conf_gap.max() < 1e-2
    assert np.all(conf[gap >= TOL_PX] < 0.05)  # only near-ties of low score move to another cell
    assert got["keypoints1"][:, 0].max() <= size1[0] - 1 and got["keypoints1"][:, 1].max() <= size1[1] - 1


def test_threshold_is_a_graph_input(matchers, sample):
    torch_m, onnx_m = matchers
    own = onnx_m.model.config.match_threshold
    onnx_m.model.with_threshold(0.2)
    try:
        got = _network_outputs(onnx_m.model, *sample)
    finally:
        onnx_m.model.with_threshold(own)
    ref = _network_outputs(torch_m.model, *sample)
    keep = ref["confidence"] > 0.2
    assert 0 < len(got["keypoints0"]) < len(ref["keypoints0"])
    np.testing.assert_array_equal(got["keypoints0"], ref["keypoints0"][keep])


def test_matcher_with_the_shipped_defaults_matches_like_torch(exported, sample):
    """The full Matcher path: the weights' prewarp (a second pass on a warped, masked image), the
    F-verification and the calibrated confidence, all from the ONNX file's metadata."""
    torch_m = Matcher("light", precision="fp32", max_size=0)
    onnx_m = Matcher(backend="onnxruntime", onnx=exported, max_size=0)
    assert onnx_m.prewarp == torch_m.prewarp == "homography"
    assert onnx_m.min_verified == torch_m.min_verified and onnx_m.calibration == torch_m.calibration
    ref, got = torch_m.match(*sample), onnx_m.match(*sample)
    assert len(ref) > len(_network_outputs(torch_m.model, *sample)["keypoints0"])  # the warp was kept
    share, gap, _, _ = _compare(ref.__dict__, got.__dict__)
    assert share >= 0.99 and (gap < TOL_PX).mean() >= 0.99


def test_no_match_above_the_threshold_gives_zero_matches(matchers, sample):
    """K = 0 through the graph's refinement (the eager network returns early there)."""
    _, onnx_m = matchers
    own = onnx_m.model.config.match_threshold
    onnx_m.model.with_threshold(0.999)
    try:
        out = _network_outputs(onnx_m.model, *sample)
        assert len(onnx_m.match(*sample)) == 0
    finally:
        onnx_m.model.with_threshold(own)
    assert out["keypoints0"].shape == (0, 2) and out["confidence"].shape == (0,)


def test_metadata_carries_the_weights_defaults(exported):
    meta = read_metadata(exported)
    shipped = read_inference_defaults(default_weights_path("light"))
    assert meta["inference"] == shipped
    assert meta["variant"] == "light" and meta["opset"] == 18
    assert meta["inputs"] == ["image0", "mask0", "image1", "mask1", "threshold"]


def test_export_refuses_a_missing_folder_in_one_line(tmp_path):
    with pytest.raises(UserError):
        export_onnx(tmp_path / "missing" / "x.onnx")
    assert not (tmp_path / "missing").exists()


def test_bad_files_give_one_line(tmp_path, capsys):
    bad = tmp_path / "corrupt.onnx"
    bad.write_bytes(b"\x08\x07garbage")
    with pytest.raises(UserError, match="not a readable ONNX model"):
        Matcher(backend="onnxruntime", onnx=bad)
    with pytest.raises(UserError, match="no such ONNX file"):
        Matcher(backend="onnxruntime", onnx=tmp_path / "missing.onnx")
    with pytest.raises(UserError, match="backend='onnxruntime'"):
        Matcher(onnx=bad)
    a, b = str(ASSETS / "sample0.jpg"), str(ASSETS / "sample1.jpg")
    out = tmp_path / "m.npz"
    assert main(["match", a, b, "-o", str(out), "--backend", "onnxruntime", "--onnx", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and not out.exists()


def test_cli_match_with_the_onnx_backend(exported, tmp_path, capsys):
    a, b = str(ASSETS / "sample0.jpg"), str(ASSETS / "sample1.jpg")
    out = tmp_path / "m.npz"
    assert main(["match", a, b, "-o", str(out), "--backend", "onnxruntime", "--onnx", str(exported)]) == 0
    assert "onnxruntime" in capsys.readouterr().out
    assert len(np.load(out)["keypoints0"]) > 300
