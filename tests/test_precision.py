"""Mixed precision: under bf16 / fp16 autocast the features run in the low dtype while the geometry
stays fp32 (ground truth: tests/test_supervision.py), and the shipped matcher keeps its accuracy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from affineformer import Matcher, build_model
from affineformer.errors import UserError
from affineformer.geometry import homography_transfer_error
from affineformer.model.affine_field import apply_affine
from affineformer.model.matching import similarity_matrix
from affineformer.runtime import PRECISIONS, autocast, bf16_is_fast, resolve_precision

ASSETS = Path(__file__).resolve().parents[1] / "src" / "affineformer" / "assets"


def fp16_autocast_supported() -> bool:
    try:
        with torch.autocast("cpu", dtype=torch.float16):
            torch.nn.functional.linear(torch.rand(2, 3), torch.rand(4, 3))
    except RuntimeError:
        return False
    return True


def test_precision_names_resolve():
    assert resolve_precision("fp32", "cpu") == "fp32" and resolve_precision("bf16", "cpu") == "bf16"
    assert resolve_precision("auto", "cpu") == ("bf16" if bf16_is_fast("cpu") else "fp32")
    assert set(PRECISIONS) == {"auto", "fp32", "bf16", "fp16"}
    with pytest.raises(UserError, match="precision must be one of"):
        resolve_precision("int8", "cpu")
    with pytest.raises(UserError, match="precision must be one of"):
        Matcher(weights=None, device="cpu", precision="half")


def test_affine_application_is_fp32_under_autocast():
    torch.manual_seed(0)
    aff = torch.randn(2, 5, 7, 2, 3) * torch.tensor([1.0, 1.0, 50.0])  # translations up to ~150 cells
    pts = torch.rand(2, 5, 7, 64, 2) * 150
    ref = apply_affine(aff, pts)
    with autocast("bf16", "cpu"):
        low = apply_affine(aff, pts)
    assert low.dtype == torch.float32 and torch.equal(ref, low)


def test_network_geometry_is_fp32_under_bf16_autocast():
    """Logits, assignment, flows, affine fields and keypoints come out in fp32, and the logits are the
    fp32 product of the (low-precision) features."""
    torch.manual_seed(0)
    net = build_model("light", weights=None, match_threshold=0.0, border_rm=0)
    img = torch.rand(1, 1, 96, 128)
    batch = {"image0": img, "image1": img.flip(-1).clone()}
    with torch.no_grad(), autocast("bf16", "cpu"):
        feats = net.extract(batch)
        out = net(batch)
    assert feats["feat_c0"].dtype == torch.bfloat16  # the features do run in bf16
    assert feats["sim_matrix"].dtype == feats["conf_matrix"].dtype == torch.float32
    ref = similarity_matrix(feats["feat_c0"], feats["feat_c1"], net.config.temperature)
    torch.testing.assert_close(feats["sim_matrix"], ref, rtol=0, atol=0)
    for block in feats["flows"]:
        for key in ("flow0", "log_sigma0", "affine0", "flow1", "affine1"):
            assert block[key].dtype == torch.float32, key
    assert len(out["keypoints0"]) > 0
    for key in ("keypoints0", "keypoints1", "confidence"):
        assert out[key].dtype == torch.float32 and bool(torch.isfinite(out[key]).all())


@pytest.fixture(scope="module")
def fp32_sample():
    return Matcher("light", device="cpu", max_size=0, precision="fp32").match(
        ASSETS / "sample0.jpg", ASSETS / "sample1.jpg"
    )


@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_shipped_matcher_keeps_its_accuracy_in_low_precision(fp32_sample, precision):
    """The shipped light weights and defaults (prewarp included) on the sample pair: at least 95 % of
    fp32's number of matches within 3 px of the pair's homography, nothing non-finite."""
    if precision == "fp16" and not fp16_autocast_supported():
        pytest.skip("fp16 autocast is not supported on this CPU build")
    H = np.loadtxt(ASSETS / "sample_H_0to1.txt")
    m = Matcher("light", device="cpu", max_size=0, precision=precision)
    assert m.precision == precision
    res = m.match(ASSETS / "sample0.jpg", ASSETS / "sample1.jpg")
    assert res.keypoints0.dtype == res.keypoints1.dtype == np.float32
    assert np.isfinite(res.keypoints0).all() and np.isfinite(res.keypoints1).all()
    assert np.isfinite(res.confidence).all()
    ok = np.sum(homography_transfer_error(H, res.keypoints0, res.keypoints1) < 3)
    ok32 = np.sum(homography_transfer_error(H, fp32_sample.keypoints0, fp32_sample.keypoints1) < 3)
    assert ok32 > 2000 and ok >= 0.95 * ok32
