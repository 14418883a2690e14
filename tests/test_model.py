"""End-to-end checks of the network: shapes, masks, odd sizes, dtypes, gradients, weights I/O."""

import math

import numpy as np
import pytest
import torch

import affineformer
from affineformer import build_model
from affineformer.errors import UserError
from affineformer.model import AffineFormer, coarse_mask, model_config, pad_image
from affineformer.weights import save_weights


@pytest.fixture(scope="module")
def light():
    torch.manual_seed(0)
    return build_model("light", weights=None)


def _pair(b, h, w, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"image0": torch.rand(b, 1, h, w, generator=g), "image1": torch.rand(b, 1, h, w, generator=g)}


def test_presets_match_the_paper_sizes():
    full, light = model_config("full"), model_config("light")
    assert (full.d_model, full.n_blocks, full.backbone) == (256, 4, "resnet_fpn")
    assert (light.d_model, light.n_blocks, light.backbone) == (128, 2, "vgg_light")
    n_light = sum(p.numel() for p in AffineFormer(light).parameters())
    n_full = sum(p.numel() for p in AffineFormer(full).parameters())
    assert abs(n_light / 2.1e6 - 1) < 0.1 and abs(n_full / 12.8e6 - 1) < 0.1
    with pytest.raises(UserError):
        model_config("huge")
    with pytest.raises(UserError):
        model_config("light", no_such_option=1)


def test_padding_and_coarse_mask():
    img, valid = pad_image(torch.rand(1, 1, 40, 70), None)
    assert img.shape[-2:] == (64, 96) and valid[0, :40, :70].all() and not valid[0, 40:].any()
    m = coarse_mask(valid)
    assert m.shape == (1, 8, 12)
    # cell centres 8c + 3.5 must lie inside the 40 x 70 image: rows 0..4, columns 0..8
    assert m[0].sum(0).max() == 5 and m[0].sum(1).max() == 9


@torch.no_grad()
def test_forward_odd_size_batch2_with_masks_is_finite(light):
    batch = _pair(2, 481, 637)
    mask = torch.ones(2, 481, 637, dtype=torch.bool)
    mask[1, 300:, :] = False  # second pair: only the top of image 1 is real
    batch["mask1"] = mask
    out = light(batch, return_intermediates=True)
    assert set(out) == {"keypoints0", "keypoints1", "confidence", "batch_indexes", "intermediates"}
    k = out["keypoints0"].shape[0]
    assert (
        out["keypoints1"].shape == (k, 2)
        and out["confidence"].shape == (k,)
        and out["batch_indexes"].shape == (k,)
    )
    inter = out["intermediates"]
    assert len(inter) == 2
    for blk in inter:
        assert blk["flow0"].shape == (2, 16, 20, 2) and blk["log_sigma1"].shape == (2, 16, 20, 2)
        assert blk["affine0"].shape == (2, 16, 20, 2, 3) and blk["fusion0"].shape == (2, 64, 80)
        for v in blk.values():
            assert torch.isfinite(v).all()
    feats = light.extract(batch)
    assert torch.isfinite(feats["conf_matrix"]).all()
    # masked cells of image 1 (second pair, rows >= 300 px) have no assignment mass
    rows = torch.arange(64).repeat_interleave(80)
    assert float(feats["conf_matrix"][1][:, rows * 8 + 3.5 > 300].sum()) == 0.0


@torch.no_grad()
def test_images_of_different_sizes(light):
    batch = {"image0": torch.rand(1, 1, 200, 300), "image1": torch.rand(1, 1, 256, 224)}
    feats = light.extract(batch)  # image 0 is padded to 224 x 320
    assert feats["hw0_c"] == (28, 40) and feats["hw1_c"] == (32, 28)
    assert feats["conf_matrix"].shape == (1, 28 * 40, 32 * 28)
    assert feats["flows"][0]["flow0"].shape == (1, 7, 10, 2) and feats["flows"][0]["flow1"].shape == (
        1,
        8,
        7,
        2,
    )


@torch.no_grad()
def test_matches_of_identical_images_are_identity():
    # a trivial known answer even without training: with identical inputs, every coarse cell's best
    # match in the other image is itself when features are discriminative. Random weights do not
    # guarantee that, so use large temperature on a model whose outputs are deterministic and check
    # the mutual matches found are consistent with the symmetry of the problem.
    torch.manual_seed(0)
    model = build_model("light", weights=None, match_threshold=0.0, border_rm=0)
    img = torch.rand(1, 1, 96, 128)
    out = model({"image0": img, "image1": img.clone()})
    assert out["keypoints0"].shape[0] > 0
    diag = (out["keypoints0"] - (out["keypoints1"] - 0)).abs().max(
        dim=1
    ).values <= model.fine_radius_px + 1e-4
    assert diag.float().mean() > 0.9


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_autocast_half_precision_is_finite(light, dtype):
    batch = _pair(1, 96, 128)
    with torch.no_grad(), torch.autocast("cpu", dtype=dtype):
        feats = light.extract(batch)
        out = light(batch)
    assert torch.isfinite(feats["sim_matrix"]).all() and torch.isfinite(feats["conf_matrix"]).all()
    for blk in feats["flows"]:
        assert all(torch.isfinite(v.float()).all() for v in blk.values())
    assert torch.isfinite(out["keypoints1"]).all()


def test_gradients_reach_every_trained_part():
    torch.manual_seed(0)
    model = build_model("light", weights=None).train()
    feats = model.extract(_pair(1, 64, 96))
    n = feats["conf_matrix"].shape[1]
    ids = torch.arange(0, n, 7)
    ref = model.refine(feats, torch.zeros_like(ids), ids, ids)
    loss = (
        feats["conf_matrix"].diagonal(dim1=1, dim2=2).sum()
        + ref["offset"].pow(2).sum()
        + 1e-3 * ref["offset"].sum()
    )
    loss = loss + sum(b["log_sigma0"].sum() + b["flow0"].sum() for b in feats["flows"])
    loss.backward()
    for name in [
        "backbone.stage0.0.0.weight",
        "attention.cross_blocks.0.local_attn.q.weight",
        "attention.cross_blocks.0.flow_head.decoder.4.weight",
        "attention.cross_blocks.1.fusion.beta",
        "refiner.head.weight",
    ]:
        p = dict(model.named_parameters())[name]
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize(
    "switch", ["use_local_attention", "use_selective_fusion", "use_affine", "use_affine_regularization"]
)
@torch.no_grad()
def test_ablation_switches_build_and_run(switch):
    model = build_model("light", weights=None, **{switch: False})
    feats = model.extract(_pair(1, 64, 64))
    assert torch.isfinite(feats["conf_matrix"]).all()
    if switch == "use_local_attention":
        assert "affine0" not in feats["flows"][0] and not hasattr(
            model.attention.cross_blocks[0], "local_attn"
        )


@torch.no_grad()
def test_weights_roundtrip_fp16_and_errors(tmp_path, light):
    path = save_weights(light, tmp_path / "w.safetensors")
    again = build_model("light", weights=path)
    batch = _pair(1, 64, 96)
    a, b = light.extract(batch)["feat_c0"], again.extract(batch)["feat_c0"]
    assert torch.allclose(a, b, atol=5e-2 * float(a.abs().max()))
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"this is not a weights file")
    with pytest.raises(UserError, match="not a valid safetensors"):
        build_model("light", weights=bad)
    with pytest.raises(UserError, match="another architecture"):
        build_model("full", weights=path)
    with pytest.raises(UserError, match="not found"):
        build_model("light", weights=tmp_path / "missing.safetensors")


def test_read_variant_names_the_network_a_file_was_saved_for(tmp_path, light):
    from affineformer.weights import read_variant

    assert read_variant(save_weights(light, tmp_path / "l.safetensors")) == "light"
    full = build_model("full", weights=None)
    assert read_variant(save_weights(full, tmp_path / "f.safetensors")) == "full"
    torch.save(light.state_dict(), tmp_path / "l.ckpt")
    assert read_variant(tmp_path / "l.ckpt") is None
    assert read_variant(tmp_path / "missing.safetensors") is None


def test_a_caveat_in_the_file_is_printed_when_it_loads(tmp_path, light):
    """A weights file may carry a caveat (an early training stage): build_model warns with it, every
    time the file loads; without one it loads silently."""
    import warnings

    from affineformer.weights import read_caveat, set_caveat

    path = save_weights(light, tmp_path / "w.safetensors")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build_model("light", weights=path)  # no caveat, no warning
    set_caveat(path, "an early training stage, below the shipped light file")
    assert read_caveat(path) == "an early training stage, below the shipped light file"
    with pytest.warns(UserWarning, match="w.safetensors: an early training stage"):
        build_model("light", weights=path)
    set_caveat(path, None)
    assert read_caveat(path) is None


def test_refinement_iterations_recentre_the_target_window(light):
    """``fine_iterations`` = 2 is the refiner applied twice, the second time on windows centred on the
    first estimate; 1 is the single pass."""
    feats = light.extract(_pair(1, 64, 96, seed=3))
    b, i, j = (torch.zeros(5, dtype=torch.long), torch.arange(10, 15), torch.arange(20, 25))
    one = light.refine(feats, b, i, j)
    f0, f1, c0 = feats["feat_f0"], feats["feat_f1"], one["keypoints0"]
    r = light.fine_radius_px
    first = one["center1"] + r * light.refiner(f0, f1, b, c0, one["center1"])
    torch.testing.assert_close(one["keypoints1"], first)
    light.config = light.config.replace(fine_iterations=2)
    try:
        two = light.refine(feats, b, i, j)
    finally:
        light.config = light.config.replace(fine_iterations=1)
    torch.testing.assert_close(two["keypoints1"], first + r * light.refiner(f0, f1, b, c0, first))
    torch.testing.assert_close(two["offset"], (two["keypoints1"] - two["center1"]) / r)
    with pytest.raises(UserError, match="fine_iterations"):
        model_config("light", fine_iterations=0)


def test_refiner_blocks_on_cpu_give_the_offsets_of_all_points_at_once(monkeypatch):
    """At inference on a CPU the refiner runs in blocks of ``CPU_BLOCK`` points: same offsets (a refiner
    with a non-zero head, so the offsets are not the zero-initialised head's zeros), several blocks run."""
    import copy

    from affineformer.model import refinement

    torch.manual_seed(1)
    refiner = copy.deepcopy(build_model("light", weights=None).refiner).eval()
    torch.nn.init.normal_(refiner.head.weight, std=0.05)
    g = torch.Generator().manual_seed(2)
    c = refiner.proj.in_features
    f0, f1 = torch.randn(1, c, 30, 40, generator=g), torch.randn(1, c, 30, 40, generator=g)
    c0 = torch.rand(50, 2, generator=g) * 70 + 4
    c1 = c0 + torch.randn(50, 2, generator=g)
    b = torch.zeros(50, dtype=torch.long)
    calls = []
    refiner.net.register_forward_hook(lambda *_: calls.append(1))
    with torch.inference_mode():
        whole = refiner(f0, f1, b, c0, c1)
        monkeypatch.setattr(refinement, "CPU_BLOCK", 8)
        blocks = refiner(f0, f1, b, c0, c1)
    assert len(calls) == 1 + 7  # all at once, then ceil(50 / 8) blocks
    assert whole.abs().min() > 1e-4
    torch.testing.assert_close(blocks, whole, rtol=0, atol=1e-6)


def test_weights_carry_validated_inference_defaults(tmp_path, light):
    from affineformer.weights import read_inference_defaults, set_inference_defaults

    path = save_weights(light, tmp_path / "w.safetensors", inference={"match_threshold": 0.05})
    assert read_inference_defaults(path) == {"match_threshold": 0.05}
    assert build_model("light", weights=path).config.match_threshold == 0.05
    caller = build_model("light", weights=path, match_threshold=0.3)
    assert caller.config.match_threshold == 0.3  # the caller's override wins
    set_inference_defaults(path, {"match_threshold": 0.1, "fine_iterations": 3})
    cfg = build_model("light", weights=path).config
    assert (cfg.match_threshold, cfg.fine_iterations) == (0.1, 3)
    assert read_inference_defaults(save_weights(light, tmp_path / "plain.safetensors")) == {}
    with pytest.raises(UserError, match="unknown inference"):
        set_inference_defaults(path, {"d_model": 64})


@pytest.mark.parametrize(
    "bad",
    [{"match_threshold": 1.5}, {"fine_iterations": 0}, {"fine_iterations": 2.0}, {"prewarp": "projective"},
     {"min_confidence": -0.1}, {"min_confidence": True}, {"min_verified_matches": -3},
     {"confidence_calibration": [[0.1, 0.05], [0.2, 0.3]]},
     {"confidence_calibration": [[0.1, 0.2], [0.2, 1.3]]},
     {"confidence_calibration": [[0.1], [0.2]]}],
)
def test_inference_defaults_out_of_range_are_refused_on_write_and_read(tmp_path, light, bad):
    """A weights file's inference defaults are range-checked like the caller's options: writing one
    out of range is refused, and a file that carries one (written by other means) fails to load in one
    line naming the setting; the shipped file's pass."""
    import json

    from safetensors.torch import save_file

    from affineformer.weights import default_weights_path, read_inference_defaults, set_inference_defaults

    key = next(iter(bad))
    path = save_weights(light, tmp_path / "w.safetensors")
    with pytest.raises(UserError, match=f"inference setting {key} must be"):
        set_inference_defaults(path, bad)
    raw = tmp_path / "raw.safetensors"
    meta = {"format": "affineformer", "inference": json.dumps(bad)}
    save_file({"x": torch.zeros(1)}, str(raw), metadata=meta)
    with pytest.raises(UserError, match=f"raw.safetensors: inference setting {key} must be"):
        read_inference_defaults(raw)
    shipped = read_inference_defaults(default_weights_path("light"))
    assert {"match_threshold", "prewarp", "confidence_calibration"} <= set(shipped)
    set_inference_defaults(path, shipped)  # every shipped value is in range
    assert read_inference_defaults(path) == shipped


def test_tiny_images_are_rejected(light):
    with pytest.raises(ValueError, match="smaller than one 8x8"):
        light({"image0": torch.rand(1, 1, 6, 50), "image1": torch.rand(1, 1, 64, 64)})


def test_package_exports_build_model():
    assert affineformer.build_model is build_model
    assert math.isclose(build_model("light", weights=None).fine_radius_px, 4.0)


def test_shipped_light_weights_load_by_default():
    import warnings

    from affineformer.weights import default_weights_path, read_state_dict

    path = default_weights_path("light")
    assert path.is_file(), "the package ships light weights"
    state, cfg = read_state_dict(path)
    assert cfg["variant"] == "light" and all(v.dtype != torch.float32 for v in state.values())  # fp16 file
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "random initialisation" warning
        model = build_model("light")
    w = model.state_dict()["refiner.head.weight"]
    # trained: the refiner head starts at zero
    assert torch.equal(w, state["refiner.head.weight"].float()) and w.abs().sum() > 0


@pytest.mark.filterwarnings("ignore:.*CPU training stage:UserWarning")
@pytest.mark.parametrize("variant", ["light", "full"])
def test_shipped_weights_match_a_known_homography(variant):
    """Each shipped file has learned to match: on a held-out texture collage under a mild known
    homography (never trained on: "val" textures), most matches land within 3 px of the truth (the
    full file at its own defaults, the paper's settings while it stores none)."""
    from affineformer.data.homography import make_homography_pair
    from affineformer.evaluation.synthetic import graded_homography_kwargs, texture_collage
    from affineformer.geometry import homography_transfer_error

    rng = np.random.default_rng(7)
    part = make_homography_pair(
        texture_collage(rng, size=(640, 480)), rng, (320, 256), crop_scale=(1.0, 1.2),
        homography=graded_homography_kwargs(0.1),
    )
    model = build_model(variant)
    with torch.no_grad():
        out = model({"image0": torch.from_numpy(part["image0"])[None, None],
                     "image1": torch.from_numpy(part["image1"])[None, None]})
    err = homography_transfer_error(part["H_0to1"], out["keypoints0"].double().numpy(),
                                    out["keypoints1"].double().numpy())
    assert len(err) >= 100 and np.mean(err < 3.0) > 0.8, (len(err), np.mean(err < 3.0))


@pytest.mark.parametrize("variant", ["light", "full"])
def test_folding_batchnorm_keeps_the_function(variant):
    """Inference-time re-parametrisation: no BatchNorm left, same backbone outputs (BN statistics made
    non-trivial first, so the fold has something to do)."""
    import copy

    torch.manual_seed(0)
    net = build_model(variant, weights=None)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    folded = copy.deepcopy(net).fold_batchnorm()
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    x = torch.rand(1, 1, 64, 96)
    with torch.no_grad():
        for a, b in zip(net.backbone(x), folded.backbone(x), strict=True):
            torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-4 * float(a.abs().max()))


def test_interpolate_weights_known_answers(tmp_path):
    from affineformer.weights import interpolate_weights, read_inference_defaults, read_state_dict

    torch.manual_seed(0)
    a_model, b_model = AffineFormer(model_config("light")), AffineFormer(model_config("light"))
    b_model.refiner.head.bias.data.fill_(0.5)  # zero-initialised in both: a known mean
    a = save_weights(a_model, tmp_path / "a.safetensors", inference={"match_threshold": 0.05})
    b = save_weights(b_model, tmp_path / "b.safetensors")
    sa, sb = read_state_dict(a)[0], read_state_dict(b)[0]
    for alpha, expect in ((0.0, sa), (1.0, sb)):
        s = read_state_dict(interpolate_weights(a, b, alpha, tmp_path / f"m{alpha}.safetensors"))[0]
        assert all(torch.equal(s[k], expect[k]) for k in s)
    m = interpolate_weights(a, b, 0.5, tmp_path / "m.safetensors")
    sm = read_state_dict(m)[0]
    assert torch.allclose(sm["refiner.head.bias"].float(), torch.full((2,), 0.25))
    k = "refiner.head.weight"
    torch.testing.assert_close(sm[k].float(), 0.5 * (sa[k].float() + sb[k].float()), atol=1e-3, rtol=0)
    assert read_inference_defaults(m) == {"match_threshold": 0.05}  # A's metadata travels
    with pytest.raises(UserError, match="different networks"):
        interpolate_weights(a, save_weights(AffineFormer(model_config("full")), tmp_path / "f.safetensors"),
                            0.5, tmp_path / "x.safetensors")


@pytest.mark.parametrize(
    ("key", "bad", "caller"),
    [("match_threshold", 1.5, lambda v: model_config("light", match_threshold=v)),
     ("fine_iterations", 0, lambda v: model_config("light", fine_iterations=v)),
     ("match_threshold", 1.5, "threshold"), ("prewarp", "projective", "prewarp"),
     ("min_confidence", 1.2, "min_confidence"), ("min_verified_matches", -3, "min_verified")],
)
def test_a_caller_and_a_weights_file_share_one_range_per_inference_option(tmp_path, light, key, bad, caller):
    """One table of ranges (affineformer.options) serves a weights file's inference defaults,
    the model config and the matcher: the same bad value is refused by both with the same range text,
    and a value inside the range is accepted by both."""
    from affineformer.inference import Matcher
    from affineformer.options import RANGES
    from affineformer.weights import set_inference_defaults

    expected = RANGES[key][1]
    path = save_weights(light, tmp_path / "w.safetensors")
    with pytest.raises(UserError) as from_file:
        set_inference_defaults(path, {key: bad})
    if callable(caller):
        with pytest.raises(UserError) as from_caller:
            caller(bad)
    else:
        with pytest.raises(UserError) as from_caller:
            Matcher(weights=None, **{caller: bad})
    assert f"inference setting {key} must be {expected}, got" in str(from_file.value)
    assert f" must be {expected}, got {bad!r}" in str(from_caller.value)
    good = {"match_threshold": 0.3, "fine_iterations": 2, "prewarp": "affine", "min_confidence": 0.5,
            "min_verified_matches": 4}[key]
    set_inference_defaults(path, {key: good})
    if callable(caller):
        caller(good)
    else:
        assert Matcher(weights=None, **{caller: good}) is not None


def test_every_storable_inference_option_has_one_range_and_the_network_checks_its_own():
    """affineformer.options holds both the stored fields and their ranges: each stored field has a
    range and no range is spare; ModelConfig.replace refuses an out-of-range value for each
    network-level field, and the network-level fields are ModelConfig fields."""
    import dataclasses

    from affineformer.model import ModelConfig
    from affineformer.options import INFERENCE_FIELDS, NETWORK_INFERENCE_FIELDS, RANGES

    assert set(RANGES) == set(INFERENCE_FIELDS) and len(INFERENCE_FIELDS) == len(set(INFERENCE_FIELDS))
    names = {f.name for f in dataclasses.fields(ModelConfig)}
    assert set(NETWORK_INFERENCE_FIELDS) <= names
    bad = {"match_threshold": -0.1, "fine_iterations": 0}
    for key in NETWORK_INFERENCE_FIELDS:
        with pytest.raises(UserError, match=f"{key} must be"):
            model_config("light").replace(**{key: bad[key]})


def test_build_model_reads_a_weights_file_once_for_tensors_defaults_and_caveat(tmp_path, light, monkeypatch):
    """``build_model`` takes the tensors, the inference defaults and the caveat from one read of the
    file (it read the header three times before), and still applies all three."""
    import affineformer.weights as weights_module
    from affineformer.weights import set_caveat

    path = save_weights(light, tmp_path / "w.safetensors", inference={"match_threshold": 0.07})
    set_caveat(path, "an early stage")
    reads = []
    real = weights_module._read_safetensors

    def counted(p, tensors=True):
        reads.append(p)
        return real(p, tensors)

    monkeypatch.setattr(weights_module, "_read_safetensors", counted)
    with pytest.warns(UserWarning, match="w.safetensors: an early stage"):
        model = build_model("light", weights=path)
    assert len(reads) == 1
    assert model.config.match_threshold == 0.07
    for name, tensor in light.state_dict().items():
        if tensor.is_floating_point():
            assert torch.allclose(model.state_dict()[name].float(), tensor.half().float()), name


def test_the_shipped_full_file_loads_with_its_caveat_and_its_calibrated_defaults():
    """``build_model("full")`` loads the shipped full file (no random initialisation): the tensors fit
    the full architecture, the file's own inference defaults (docs/weights.md, picked on validation
    pairs by scripts/calibrate_inference.py and scripts/calibrate_confidence.py) reach the network and
    the matcher, and its caveat is printed as a warning."""
    from affineformer.inference import Matcher
    from affineformer.weights import (
        default_weights_path,
        read_caveat,
        read_inference_defaults,
        read_state_dict,
        read_variant,
    )

    path = default_weights_path("full")
    assert read_variant(path) == "full"
    defaults = read_inference_defaults(path)
    assert {k: defaults[k] for k in ("match_threshold", "fine_iterations", "prewarp")} == {
        "match_threshold": 0.1, "fine_iterations": 2, "prewarp": "similarity"}
    assert defaults["min_verified_matches"] == 80  # docs/design.md "Pairs that do not overlap"
    knots_x, knots_y = defaults["confidence_calibration"]
    assert len(knots_x) >= 2 and knots_y[0] <= 0.5 <= knots_y[-1]
    assert "light file stays the default" in read_caveat(path)
    with pytest.warns(UserWarning, match="affineformer-full.safetensors: a CPU training stage"):
        model = build_model("full")
    assert (model.config.match_threshold, model.config.fine_iterations) == (0.1, 2)
    with pytest.warns(UserWarning, match="a CPU training stage"):
        full_matcher = Matcher(variant="full")
    assert (full_matcher.prewarp, full_matcher.min_verified) == ("similarity", 80)
    state = model.state_dict()
    stored, _ = read_state_dict(path)
    assert set(stored) == set(state)
    name = "backbone.stem.0.weight"
    assert torch.equal(state[name].half(), stored[name])


def test_the_shipped_full_file_returns_no_matches_on_a_pair_of_different_scenes():
    """The full file's overlap check (``min_verified_matches`` 80, docs/design.md "Pairs that do not
    overlap"): the demo photo against a rendered room, two different scenes, gives no match at the
    file's defaults, while the same pair with the check off gets some (so the check is what empties it)
    and the demo pair itself, one scene, keeps more than 80."""
    from affineformer.data.synthetic import render_pair
    from affineformer.inference import Matcher
    from test_layout import ASSETS

    photo, other_photo = str(ASSETS / "sample0.jpg"), str(ASSETS / "sample1.jpg")
    room = (render_pair(5, 0, 640, 480, difficulty=0.3)["image0"][0].numpy() * 255).astype(np.uint8)
    with pytest.warns(UserWarning, match="a CPU training stage"):
        shipped = Matcher(variant="full", device="cpu")
    with pytest.warns(UserWarning, match="a CPU training stage"):
        unchecked = Matcher(variant="full", device="cpu", min_verified=0)
    assert shipped.min_verified == 80
    assert len(unchecked.match(photo, room)) > 0
    assert len(shipped.match(photo, room)) == 0
    assert len(shipped.match(photo, other_photo)) > 80
