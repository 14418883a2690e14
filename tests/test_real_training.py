"""Training on real footage: sparse-track ground truth, the epipolar loss and the ``real`` dataset.

Known answers: tracks placed at the cell centres of a rendered pair give exactly the depth path's
coarse matches; tracks of a translation give exactly its flow; exact correspondences lie on their
epipolar lines and a 2 px shift across the line reads 2 px; the dataset's tracks, intrinsics and
poses stay consistent through its resize and crop.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from affineformer.data.real.dataset import RealTracksDataset, view_transform
from affineformer.data.real.pseudo_gt import SceneModel
from affineformer.data.synthetic import render_pair
from affineformer.errors import UserError
from affineformer.training.losses import LossConfig, epipolar_loss, flow_loss, focal_loss
from affineformer.training.supervision import (
    COARSE_STRIDE,
    coarse_ground_truth,
    epipolar_line_distance,
    flow_ground_truth,
    warp_points,
)
from test_supervision import _pairs, homography_batch

TRAIN_SCENE = "dlib-bobot-table"


def _batched(sample: dict) -> dict:
    return {k: v[None] for k, v in sample.items() if isinstance(v, torch.Tensor)}


def _rendered_batch() -> dict:
    return _batched(render_pair(3, 0, 160, 128, difficulty=0.4, supersample=1))


def _as_tracks(batch: dict, x0: torch.Tensor, x1: torch.Tensor) -> dict:
    """``batch`` without depth, with one pair's tracks ``x0``, ``x1`` ``(K, 2)``."""
    out = {k: v for k, v in batch.items() if not k.startswith("depth") and k != "H_0to1"}
    out["tracks0"], out["tracks1"] = x0[None].float(), x1[None].float()
    out["tracks_valid"] = torch.ones(1, x0.shape[0], dtype=torch.bool)
    return out


def test_tracks_at_cell_centres_give_the_depth_ground_truth():
    batch = _rendered_batch()
    hw = (128 // COARSE_STRIDE, 160 // COARSE_STRIDE)
    dense = coarse_ground_truth(batch, hw, hw)
    assert dense["b_ids"].numel() > 50
    i = dense["i_ids"]
    x0 = torch.stack([i % hw[1], i // hw[1]], -1).float() * COARSE_STRIDE + (COARSE_STRIDE - 1) / 2
    x1 = dense["warp0"][0, i]
    sparse = coarse_ground_truth(_as_tracks(batch, x0, x1), hw, hw)
    assert _pairs(sparse) == _pairs(dense)
    assert torch.equal(sparse["track0"][torch.argsort(sparse["i_ids"])], x0[torch.argsort(i)])
    # only the rows and columns of tracked cells are known; the positives are among them
    w = sparse["conf_weight"][0]
    assert w[i].all() and w[:, dense["j_ids"]].all()
    untracked0 = ~torch.isin(torch.arange(w.shape[0]), i)
    untracked1 = ~torch.isin(torch.arange(w.shape[1]), dense["j_ids"])
    assert not w[untracked0][:, untracked1].any()


def test_tracks_pointing_to_two_cells_are_dropped():
    batch = _as_tracks(_rendered_batch(), torch.tensor([[3.5, 3.5], [4.5, 4.0], [19.5, 3.5]]),
                       torch.tensor([[3.5, 3.5], [13.5, 3.5], [27.5, 3.5]]))
    gt = coarse_ground_truth(batch, (16, 20), (16, 20))
    assert _pairs(gt) == {(0, 2, 3)}  # cell 0 of image 0 is ambiguous (cells 0 and 1 of image 1)


def test_focal_loss_ignores_unknown_entries():
    conf = torch.full((1, 4, 4), 0.5)
    gt = torch.zeros(1, 4, 4, dtype=torch.bool)
    gt[0, 0, 0] = True
    known = torch.zeros(1, 4, 4, dtype=torch.bool)
    known[0, 0, :] = known[0, :, 0] = True
    confident_elsewhere = conf.clone()
    confident_elsewhere[0, 1:, 1:] = 0.99  # unknown entries: must not change the loss
    assert focal_loss(conf, gt, known) == pytest.approx(focal_loss(confident_elsewhere, gt, known).item())
    assert focal_loss(conf, gt, None) < focal_loss(confident_elsewhere, gt, None)


def _translation_tracks() -> tuple[dict, dict]:
    """A 128x128 pair related by a translation (7.25, -3.5) px, and the same pair without its
    homography, with tracks on a 3-px grid instead."""
    H = torch.tensor([[1.0, 0.0, 7.25], [0.0, 1.0, -3.5], [0.0, 0.0, 1.0]])
    batch = homography_batch(H, 128, 128)
    ys, xs = torch.meshgrid(torch.arange(0, 128, 3.0), torch.arange(0, 128, 3.0), indexing="ij")
    x0 = torch.stack([xs.flatten(), ys.flatten()], -1)
    x1, ok = warp_points(batch, x0, torch.zeros(len(x0), dtype=torch.long))
    return batch, _as_tracks(batch, x0[ok], x1[ok])


def test_tracks_of_a_translation_give_its_flow():
    batch, tracks = _translation_tracks()
    sparse = flow_ground_truth(tracks, (16, 16), (16, 16))
    dense = flow_ground_truth(batch, (16, 16), (16, 16))
    for k in (0, 1):
        v = sparse[f"valid{k}"]
        assert v.sum() >= 12 and not (v & ~dense[f"valid{k}"]).any()
        assert torch.allclose(sparse[f"flow{k}"][v], dense[f"flow{k}"][v], atol=1e-4)


def test_track_flow_off_leaves_no_flow_target():
    _, tracks = _translation_tracks()
    on = flow_ground_truth({**tracks, "track_flow": torch.tensor([True])}, (16, 16), (16, 16))
    off = flow_ground_truth({**tracks, "track_flow": torch.tensor([False])}, (16, 16), (16, 16))
    plain = flow_ground_truth(tracks, (16, 16), (16, 16))
    assert on["valid0"].sum() >= 12 and torch.equal(on["valid0"], plain["valid0"])
    assert not off["valid0"].any() and not off["valid1"].any()
    pred = {"flow0": torch.zeros(1, 4, 4, 2, requires_grad=True), "log_sigma0": torch.zeros(1, 4, 4, 2),
            "flow1": torch.zeros(1, 4, 4, 2), "log_sigma1": torch.zeros(1, 4, 4, 2)}
    assert flow_loss([pred], off).item() == 0.0 and flow_loss([pred], on).item() > 0.0


def test_epipolar_distance_known_answers():
    batch = _rendered_batch()
    ys, xs = torch.meshgrid(torch.arange(5.0, 128, 9), torch.arange(5.0, 160, 9), indexing="ij")
    x0 = torch.stack([xs.flatten(), ys.flatten()], -1)
    b = torch.zeros(len(x0), dtype=torch.long)
    x1, ok = warp_points(batch, x0, b)
    x0, x1, b = x0[ok], x1[ok], b[ok]
    assert len(x0) > 50
    d = epipolar_line_distance(x0, x1, b, batch)
    assert d.max() < 2e-2
    # move each point 2 px across its epipolar line (the line from the pose, written out here)
    T = batch["T_0to1"][0].double()
    t = T[:3, 3]
    tx = torch.tensor([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]], dtype=torch.float64)
    K0, K1 = batch["K0"][0].double(), batch["K1"][0].double()
    F = torch.linalg.inv(K1).T @ tx @ T[:3, :3] @ torch.linalg.inv(K0)
    lines = torch.cat([x0.double(), torch.ones(len(x0), 1, dtype=torch.float64)], -1) @ F.T
    normal = (lines[:, :2] / lines[:, :2].norm(dim=-1, keepdim=True)).float()
    for step in (2.0, -2.0):
        moved = epipolar_line_distance(x0, x1 + step * normal, b, batch)
        assert torch.allclose(moved, torch.full_like(moved, 2.0), atol=2e-2)
    along = torch.stack([-normal[:, 1], normal[:, 0]], -1)  # sliding along the line costs nothing
    assert epipolar_line_distance(x0, x1 + 3.0 * along, b, batch).max() < 3e-2
    assert epipolar_loss(d, torch.ones_like(d, dtype=torch.bool), 4.0) < 1e-4


# ------------------------------------------------------------------------------- the dataset
def _look_at(centre, target=(0.0, 0.0, 0.0)) -> np.ndarray:
    c, t = np.asarray(centre, float), np.asarray(target, float)
    z = (t - c) / np.linalg.norm(t - c)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ c
    return T


def _tiny_train_cache(tmp_path, size=(320, 240)) -> SceneModel:
    """A train scene in the build's layout: three cameras around random points, exact projections."""
    rng = np.random.default_rng(1)
    w, h = size
    K = np.array([[300.0, 0.0, (w - 1) / 2], [0.0, 300.0, (h - 1) / 2], [0.0, 0.0, 1.0]])
    Ts = [_look_at(c) for c in ([0.0, 0.0, -6.0], [1.0, 0.2, -5.8], [-0.8, -0.3, -5.9])]
    X = rng.uniform(-1.5, 1.5, (400, 3))
    oi, op, oxy = [], [], []
    for k, T in enumerate(Ts):
        cam = X @ T[:3, :3].T + T[:3, 3]
        xy = (cam @ K.T)[:, :2] / cam[:, 2:3]
        inside = (xy[:, 0] > 0) & (xy[:, 0] < w - 1) & (xy[:, 1] > 0) & (xy[:, 1] < h - 1)
        for p in np.nonzero(inside)[0]:
            oi.append(k), op.append(p), oxy.append(xy[p])
    names = [f"f{k}.png" for k in range(3)]
    model = SceneModel(names=names, K=np.stack([K] * 3), T_cw=np.stack(Ts), sizes=np.array([size] * 3),
                       points=X, obs_image=np.array(oi), obs_point=np.array(op), obs_xy=np.array(oxy),
                       stats={"registered": 3})
    root = tmp_path / TRAIN_SCENE
    (root / "images").mkdir(parents=True)
    for n in names:
        img = cv2.resize((rng.random((24, 32)) * 255).astype(np.uint8), size, interpolation=cv2.INTER_CUBIC)
        cv2.imwrite(str(root / "images" / n), img)
    model.save(root / "model.npz")
    pairs = [{"i": 0, "j": 1}, {"i": 0, "j": 2}, {"i": 1, "j": 2}]
    (root / "pairs.json").write_text(json.dumps({"pairs": pairs}))
    return model


@pytest.mark.parametrize("zoom", [(1.0, 1.0), (1.3, 1.6)])
def test_dataset_tracks_intrinsics_and_poses_agree(tmp_path, zoom):
    _tiny_train_cache(tmp_path)
    ds = RealTracksDataset(root=tmp_path, size=(384, 288), zoom=zoom, seed=0, photometric=False)
    assert len(ds) == 3
    for idx in range(3):
        s = ds[idx]
        batch = _batched(s)
        v = s["tracks_valid"]
        assert v.sum() > 50
        x0, x1 = s["tracks0"][v], s["tracks1"][v]
        b = torch.zeros(len(x0), dtype=torch.long)
        assert epipolar_line_distance(x0, x1, b, batch).max() < 1e-3
        # every kept track lies on the real pixels of both views
        for k, x in ((0, x0), (1, x1)):
            ij = torch.floor(x + 0.5).long()
            assert s[f"mask{k}"][ij[:, 1], ij[:, 0]].all()
        assert s["image0"].shape == (1, 288, 384) and s["dataset_name"] == "real"


def test_view_transform_fits_and_crops():
    rng = np.random.default_rng(0)
    new, scale, offset = view_transform(320, 240, (384, 288), 1.0, rng)
    assert new == (384, 288) and scale == pytest.approx((320 / 384, 240 / 288)) and offset == (0, 0)
    new, _, (ox, oy) = view_transform(320, 240, (384, 288), 1.5, rng)
    assert new == (576, 432) and 0 <= ox <= 192 and 0 <= oy <= 144


def test_dataset_refuses_evaluation_scenes(tmp_path):
    with pytest.raises(UserError, match="'val' split"):
        RealTracksDataset(root=tmp_path, scenes=["kivy-city"])
    with pytest.raises(UserError, match="not built"):
        RealTracksDataset(root=tmp_path)


def test_training_step_on_real_tracks_exercises_every_term(tmp_path):
    from affineformer.training.module import AffineFormerModule

    _tiny_train_cache(tmp_path)
    ds = RealTracksDataset(root=tmp_path, size=(320, 256), seed=0, photometric=False)
    batch = torch.utils.data.default_collate([ds[0]])
    torch.manual_seed(0)
    module = AffineFormerModule({"variant": "light"},
                                loss={"lambda_epi": 1.0, "fine_pred_threshold": 0.0})
    feats = module.model.extract(batch)
    gt = coarse_ground_truth(batch, feats["hw0_c"], feats["hw1_c"], feats["mask0_c"], feats["mask1_c"])
    assert gt["b_ids"].numel() > 30
    fine = module._fine_on_tracks(feats, gt, batch)
    assert fine["valid"].sum() > 30 and fine["epi_distance"].numel() > 0
    out = module.compute_losses(batch)
    for k in ("loss", "loss_ce", "loss_f", "loss_cs", "loss_flow", "loss_epi"):
        assert torch.isfinite(out[k]), k
    out["loss"].backward()
    assert module.model.refiner.head.weight.grad.abs().sum() > 0
    assert LossConfig().lambda_epi == 0.0  # off unless a config asks for it


def test_build_reads_photos_from_a_debian_package(tmp_path):
    from affineformer.data.real.build import read_images
    from affineformer.data.real.sources import SCENES
    from test_photos import _deb

    scene = next(s for s in SCENES if s.name == TRAIN_SCENE)
    assert scene.archive == "deb" and scene.split == "train"
    png = cv2.imencode(".png", np.full((6, 8), 128, np.uint8))[1].tobytes()
    files = {f"{scene.member}/frame_{k:06d}.png": png for k in range(3)}
    files[f"{scene.member}/license.txt"] = b"CC-BY-SA"
    files[f"{scene.member}/nested/frame_x.png"] = png  # only files directly in the folder
    deb = _deb(tmp_path / "libdlib19.1_19.24+dfsg-1_amd64.deb", files)
    names = read_images(scene, deb, tmp_path / "out")
    assert names == [f"frame_{k:06d}.png" for k in range(3)]
    assert cv2.imread(str(tmp_path / "out" / names[0]), cv2.IMREAD_GRAYSCALE).shape == (6, 8)


def test_all_means_the_evaluation_splits():
    from affineformer.data.real import scenes_of

    assert {s.split for s in scenes_of("all")} == {"val", "test"}
    assert [s.name for s in scenes_of("train")] == [TRAIN_SCENE]


def test_validate_weights_rule(load_script):
    mod = load_script("validate_weights")

    def res(real, rendered, hom):
        return {"real-val": {"auc@10": real}, "rendered-777": {"auc@10": rendered},
                "photo-homography-777": {"auc@3px": hom}}

    base = res(59.0, 60.0, 90.0)
    assert mod.verdict(base, res(60.0, 58.0, 89.0), 1.0, 2.0, 1.0)[0]  # every bound met exactly
    assert not mod.verdict(base, res(59.9, 70.0, 95.0), 1.0, 2.0, 1.0)[0]  # real val gain too small
    assert not mod.verdict(base, res(65.0, 57.9, 95.0), 1.0, 2.0, 1.0)[0]  # rendered pose lost > 2
    ok, lines = mod.verdict(base, res(65.0, 60.0, 88.9), 1.0, 2.0, 1.0)
    assert not ok and lines[2].endswith("FAIL") and lines[0].endswith("pass")
    # another validation stream names its two synthetic sets
    rename = {"rendered-777": "rendered-9001", "photo-homography-777": "photo-homography-9001"}
    other = {rename.get(k, k): v for k, v in res(60.0, 58.0, 89.0).items()}
    base9001 = {rename.get(k, k): v for k, v in base.items()}
    ok, lines = mod.verdict(base9001, other, 1.0, 2.0, 1.0, stream=9001)
    assert ok and "rendered-9001" in lines[1]


def test_validate_weights_candidate_options(load_script):
    mod = load_script("validate_weights")
    assert mod.parse_options(["min_confidence=0.5", "prewarp=none", "min_verified=0"]) == {
        "min_confidence": 0.5, "prewarp": "none", "min_verified": 0}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        mod.parse_options(["min_confidence"])
    with pytest.raises(ValueError, match="unknown matcher option 'min_confidance'"):
        mod.parse_options(["min_confidance=0.5"])
    assert mod.main(["x.safetensors", "--candidate-option", "bogus=1"]) == 2  # one line, no traceback
    # the names it accepts are the matcher's own parameters
    import inspect

    from affineformer.methods import AFFINEFORMER_OPTIONS
    from affineformer.methods.affineformer import AffineFormerMatcher

    params = list(inspect.signature(AffineFormerMatcher.__init__).parameters)
    assert params[:4] == ["self", "variant", "weights", "device"]
    assert tuple(params[4:]) == AFFINEFORMER_OPTIONS


def test_validate_weights_candidate_defaults(load_script):
    """A same-variant candidate runs with the baseline's inference metadata unless it is told to keep
    its own (a candidate refitted like the baseline); another variant always keeps its own."""
    mod = load_script("validate_weights")
    base = {"match_threshold": 0.05, "confidence_calibration": [[0.0, 0.0], [1.0, 1.0]],
            "min_confidence": 0.8}
    refit = {"match_threshold": 0.02, "confidence_calibration": [[0.0, 0.1], [1.0, 1.0]],
             "min_confidence": 0.8}
    to_write, msg = mod.candidate_defaults(base, refit, same_variant=True, keep=False)
    assert to_write == base and to_write is not base and "wrote the baseline's" in msg
    assert mod.candidate_defaults(base, dict(base), True, False) == (None, "")  # nothing to write
    to_write, msg = mod.candidate_defaults(base, refit, True, keep=True)
    assert to_write is None and "keeps its own" in msg and "0.02" in msg and "no confidence map" not in msg
    _, msg = mod.candidate_defaults(base, {"match_threshold": 0.2}, True, keep=True)
    assert "no confidence map" in msg
    to_write, msg = mod.candidate_defaults(base, refit, same_variant=False, keep=False)
    assert to_write is None and "another variant" in msg


def test_validation_benchmarks_need_the_training_photos(tmp_path, monkeypatch):
    from affineformer.evaluation import benchmarks

    monkeypatch.setattr(benchmarks, "TRAINING_PHOTOS", tmp_path / "missing.txt")
    with pytest.raises(UserError, match="fetch_training_photos"):
        benchmarks.validation_benchmarks()


def test_rerun_readme_tables_lists_every_table_with_the_given_weights(tmp_path):
    """scripts/rerun_readme_tables.sh (DRY=1 prints its commands): every two-view table of the README,
    each with the weights it was given; a table whose log ends with its wall time is not run again;
    a missing file is refused in one line."""
    import os
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "rerun_readme_tables.sh"
    env = {**os.environ, "DRY": "1"}
    out = subprocess.run(["bash", str(script), "W.safetensors", str(tmp_path / "o")], env=env,
                         capture_output=True, text=True, check=True).stdout.splitlines()
    names = [line.split(":", 1)[0] for line in out]
    assert names == ["pose16", "pose16-none", "hom16", "hom16-none", "held16", "held16-none", "real-test",
                     "real-val", "epipolar-px-test",
                     "epipolar-px-val", "prewarp-vs-none", "plaza48", "plaza48-none", "zoom24",
                     "zoom24-search", "rot24", "rot24-search"]
    assert all("--weights W.safetensors" in line for line in out)
    assert "--methods affineformer,sift," in out[0] and "--methods affineformer --prewarp none" in out[1]
    # ALSO= adds AffineFormer methods to every eval table (both variants in one run), not to the scripts
    also = subprocess.run(["bash", str(script), "W.safetensors", str(tmp_path / "o")],
                          env={**env, "ALSO": "affineformer-light"}, capture_output=True, text=True,
                          check=True).stdout.splitlines()
    evals = [line for line in also if " eval " in line]
    assert len(evals) == 14 and all("--methods affineformer,affineformer-light" in line for line in evals)
    assert all("affineformer-light" not in line for line in also if " eval " not in line)
    only = subprocess.run(["bash", str(script), "W.safetensors", str(tmp_path / "o")],
                          env={**env, "ONLY": "plaza48,real-test"}, capture_output=True, text=True,
                          check=True).stdout.splitlines()
    assert [line.split(":", 1)[0] for line in only] == ["real-test", "plaza48"]  # the script's order
    done = tmp_path / "o"
    done.mkdir(exist_ok=True)
    (done / "pose16.txt").write_text("== pose16: affineformer eval ...\n...\n== pose16: 301 s (16:30 UTC)\n")
    (done / "hom16.txt").write_text("== hom16: affineformer eval ...\nreal-val:  75%|\n")  # interrupted
    again = subprocess.run(["bash", str(script), "W.safetensors", str(done)], env=env,
                           capture_output=True, text=True, check=True).stdout.splitlines()
    assert again[0] == f"pose16: done ({done}/pose16.txt)"
    assert all("--weights W.safetensors" in line for line in again[1:]) and again[2].startswith("hom16: ")
    env.pop("DRY")
    bad = subprocess.run(["bash", str(script), str(tmp_path / "missing.safetensors"), str(tmp_path / "o")],
                         env=env, capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip().startswith("error: weights file not found")
