"""Training pipeline: config validation, LR schedule, sampling, overfitting a fixed batch, exact resume,
weight export, and a 2-process DDP run on CPU (gloo)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from affineformer.errors import UserError
from affineformer.training import TrainConfig, export_weights, load_config, train
from affineformer.training.config import OptimSection, expand_value
from affineformer.training.data import MixedBatchSampler
from affineformer.training.module import AffineFormerModule, sample_fine_matches
from affineformer.training.schedule import lr_factor

REPO = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- config
def test_shipped_configs_carry_the_paper_recipes():
    md = load_config(REPO / "configs/megadepth-full.yaml")
    sn = load_config(REPO / "configs/scannet-light.yaml")
    assert (md.model.variant, md.optim.lr, md.optim.warmup, md.optim.milestones) == (
        "full", 1e-3, 3.0, (8.0, 12.0, 16.0, 20.0, 24.0))
    assert md.data.batch_size * md.trainer.devices == 8 and md.loss.lambda_cs == 1.0
    assert md.data.train[0].kwargs["img_resize"] == 832
    assert (sn.model.variant, sn.optim.lr, sn.optim.warmup) == ("light", 3e-3, 1.0)
    assert sn.optim.milestones == tuple(float(e) for e in range(3, 30, 3))
    assert sn.data.batch_size * sn.trainer.devices == 32 and sn.loss.lambda_cs == 5.0
    assert sn.data.train[0].kwargs["img_resize"] == (640, 480)
    for cfg in (md, sn):
        assert cfg.trainer.max_epochs == 30 and cfg.loss.lambda_flow == 0.1


@pytest.mark.parametrize("path", sorted((REPO / "configs").glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_config_loads(path):
    cfg = load_config(path)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg  # round trip through plain dicts


def test_config_base_merges_mappings_and_replaces_lists(tmp_path):
    (tmp_path / "a.yaml").write_text(
        "data:\n  batch_size: 2\n  train:\n"
        "    - {type: synthetic, length: 4}\n    - {type: synthetic, length: 5}\n"
        "optim: {lr: 1.0e-3, weight_decay: 0.2}\n"
    )
    (tmp_path / "b.yaml").write_text(
        "base: a.yaml\ndata:\n  train:\n    - {type: synthetic, length: 7}\noptim: {lr: 5.0e-4}\n"
    )
    cfg = load_config(tmp_path / "b.yaml")
    assert cfg.data.batch_size == 2 and [d.kwargs["length"] for d in cfg.data.train] == [7]
    assert (cfg.optim.lr, cfg.optim.weight_decay) == (5e-4, 0.2)
    (tmp_path / "a.yaml").write_text("base: b.yaml\n")
    with pytest.raises(UserError, match="loops back"):
        load_config(tmp_path / "b.yaml")
    # the shipped stage configs written on their bases equal the stage they replace
    stage3 = load_config(REPO / "configs/synthetic-light-stage3.yaml")
    assert (stage3.data.batch_size, stage3.optim.lr, stage3.trainer.seed) == (1, 2.5e-4, 2)
    assert stage3.loss == load_config(REPO / "configs/synthetic-light-stage2.yaml").loss


def test_stage2_covers_the_viewpoint_range_of_the_synthetic_benchmarks():
    """The second stage of the shipped weights trains on the whole graded range the synthetic
    benchmarks evaluate (their hardest pair: 45 degrees, x2 scale; scene difficulty 1)."""
    from affineformer.evaluation.synthetic import graded_homography_kwargs

    cfg = load_config(REPO / "configs/synthetic-light-stage2.yaml")
    hardest = graded_homography_kwargs(1.0)
    (hom,) = [d for d in cfg.data.train if d.type == "homography"]
    h = hom.kwargs["homography"]
    assert h["max_angle"] >= hardest["max_angle"]
    assert h["scale"][0] <= hardest["scale"][0] and h["scale"][1] >= hardest["scale"][1]
    for d in cfg.data.train:
        if d.type == "synthetic":
            assert tuple(d.kwargs["difficulty"]) == (0.0, 1.0)


@pytest.mark.parametrize(
    "values",
    [
        {"trainer": {"max_step": 3}},  # typo
        {"optimizer": {}},  # unknown section
        {"optim": {"lr": "fast"}},  # wrong type
        {"optim": {"warmup_unit": "hour"}},
        {"model": {"variant": "light", "d_modle": 64}},
        {"data": {"train": [{"type": "imagenet"}]}},
        {"loss": {"lambda_cs": 1, "focal": True}},
    ],
)
def test_bad_config_raises_user_error(values):
    with pytest.raises(UserError):
        TrainConfig.from_dict(values)


def test_environment_variables_in_dataset_paths():
    env = {"ROOT": "/data/md"}
    assert expand_value({"root": "${ROOT}/x", "n": 3, "l": ("${MISSING:-a}", "b")}, env) == {
        "root": "/data/md/x", "n": 3, "l": ("a", "b")}
    with pytest.raises(UserError, match="MISSING"):
        expand_value("${MISSING}", env)


# --------------------------------------------------------------------------- schedule
def test_lr_schedule_warmup_and_halving():
    cfg = OptimSection(warmup=3, warmup_unit="epoch", warmup_start_ratio=0.1, milestones=(8, 12),
                       milestone_unit="epoch", gamma=0.5)
    spe = 10  # steps per epoch
    expected = {0: 0.1, 15: 0.1 + 0.9 * 0.5, 29: 0.1 + 0.9 * 29 / 30, 30: 1.0, 79: 1.0, 80: 0.5, 119: 0.5,
                120: 0.25, 500: 0.25}
    for step, value in expected.items():
        assert lr_factor(step, cfg, spe) == pytest.approx(value), step
    by_epoch = OptimSection(warmup=2, warmup_unit="epoch", warmup_start_ratio=0.0, milestones=(3,),
                            interval="epoch")
    assert [lr_factor(e, by_epoch, 999) for e in range(5)] == pytest.approx([0.0, 0.5, 1.0, 0.5, 0.5])


# --------------------------------------------------------------------------- sampling
def test_sample_fine_matches_is_bounded_and_pads_ground_truth():
    pred = tuple(torch.arange(1000) for _ in range(3))
    gt = tuple(torch.arange(5000, 5300) for _ in range(3))
    b, i, j = sample_fine_matches(pred, gt, max_matches=500, min_gt=200)
    assert b.numel() == 500 and int((b >= 5000).sum()) == 200
    few_pred = tuple(torch.arange(50) for _ in range(3))
    b, _, _ = sample_fine_matches(few_pred, gt, max_matches=500, min_gt=200)
    assert b.numel() == 350 and int((b >= 5000).sum()) == 300  # all GT, all predictions
    empty = tuple(torch.zeros(0, dtype=torch.long) for _ in range(3))
    assert sample_fine_matches(empty, empty, 500, 200)[0].numel() == 0


def test_mixed_batch_sampler_keeps_batches_within_one_dataset():
    lengths, weights = [10, 1000, 5], [1.0, 1.0, 2.0]
    sampler = MixedBatchSampler(lengths, weights, batch_size=4, samples_per_epoch=16000, seed=3)
    assert len(sampler) == 4000
    counts = [0, 0, 0]
    for batch in sampler:
        d = 0 if batch[0] < 10 else 1 if batch[0] < 1010 else 2
        lo, hi = [(0, 10), (10, 1010), (1010, 1015)][d]
        assert all(lo <= k < hi for k in batch)
        counts[d] += 1
    assert counts[2] / 4000 == pytest.approx(0.5, abs=0.03)
    assert counts[0] / 4000 == pytest.approx(0.25, abs=0.03)
    # Two DDP ranks draw different batches; each rank runs half the epoch.
    r0 = MixedBatchSampler(lengths, weights, 4, 16, rank=0, world_size=2)
    r1 = MixedBatchSampler(lengths, weights, 4, 16, rank=1, world_size=2)
    assert len(r0) == 2 and list(r0) != list(r1)
    # Scene-balanced: a 2-item scene is drawn as often as a 98-item one.
    groups = [[np.arange(2), np.arange(2, 100)]]
    scene = MixedBatchSampler([100], [1.0], 1, 4000, seed=0, groups=groups)
    first = sum(batch[0] < 2 for batch in scene)
    assert first / 4000 == pytest.approx(0.5, abs=0.04)


# --------------------------------------------------------------------------- training
def _homography_batch(size: int = 64, seed: int = 0) -> dict:
    from affineformer.data.homography import make_homography_pair
    from affineformer.data.textures import procedural_texture

    rng = np.random.default_rng(seed)
    part = make_homography_pair(procedural_texture(seed, 256), rng, (size, size), (1.0, 1.5),
                                {"max_angle": 10.0, "scale": (0.9, 1.1), "max_perspective": 0.05})
    batch = {k: torch.from_numpy(part[k])[None] for k in ("image0", "image1", "mask0", "mask1")}
    batch["image0"], batch["image1"] = batch["image0"][:, None], batch["image1"][:, None]
    batch["H_0to1"] = torch.from_numpy(part["H_0to1"]).float()[None]
    return batch


def _loss_at(module: AffineFormerModule, batch: dict) -> float:
    torch.manual_seed(0)  # the same fine-match sample each time
    with torch.no_grad():
        return module.compute_losses(batch)["loss"].item()


@pytest.mark.parametrize("precision", ["32-true", "bf16-mixed"])
def test_training_steps_lower_the_loss_on_a_fixed_batch(precision):
    """fp32 and Lightning's bf16 mixed precision on the CPU (ground truth and losses stay fp32)."""
    import lightning as L

    torch.manual_seed(0)
    batch = _homography_batch()
    module = AffineFormerModule({"variant": "light"}, {"fine_max_matches": 128, "fine_min_gt": 64},
                                {"lr": 1e-3, "warmup": 0})
    module.train()
    before = _loss_at(module, batch)
    loader = torch.utils.data.DataLoader([batch] * 6, batch_size=None)
    trainer = L.Trainer(accelerator="cpu", max_steps=6, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, gradient_clip_val=0.5,
                        precision=precision)
    trainer.fit(module, train_dataloaders=loader)
    module.train()
    after = _loss_at(module, batch)
    assert trainer.global_step == 6
    print(f"fixed-batch loss {before:.3f} -> {after:.3f}")
    assert after < 0.8 * before, (before, after)


def _write_images(root: Path, n: int = 3) -> Path:
    from affineformer.data.textures import procedural_texture

    root.mkdir(parents=True, exist_ok=True)
    for s in range(n):
        cv2.imwrite(str(root / f"tex{s}.png"), (procedural_texture(s, 128) * 255).astype(np.uint8))
    return root


def _tiny_config(image_root: Path, samples_per_epoch: int = 4, **trainer) -> dict:
    return {
        "model": {"variant": "light"},
        "data": {"batch_size": 1, "samples_per_epoch": samples_per_epoch, "train": [
            {"type": "homography", "root": str(image_root), "size": [64, 64], "length": 8,
             "photometric": False}]},
        "loss": {"fine_max_matches": 64, "fine_min_gt": 32},
        "optim": {"lr": 1e-3, "warmup": 1, "warmup_unit": "epoch", "milestones": [1],
                  "milestone_unit": "epoch"},
        "trainer": {"accelerator": "cpu", "log_every_n_steps": 1, "checkpoint_every_n_steps": 100,
                    "progress_bar": False} | trainer,
    }


def _csv_rows(output: Path) -> list[dict]:
    rows = []
    for path in sorted(output.glob("logs/version_*/metrics.csv")):
        with open(path) as f:
            rows += [r for r in csv.DictReader(f) if r.get("loss")]
    return rows


def test_resume_restores_step_optimizer_and_schedule_then_exports(tmp_path):
    from affineformer import build_model

    images = _write_images(tmp_path / "img")
    cfg = TrainConfig.from_dict(_tiny_config(images, samples_per_epoch=2, max_steps=3))
    out = tmp_path / "run"
    last = train(cfg, out)
    state = torch.load(last, map_location="cpu", weights_only=True)
    assert state["global_step"] == 3
    with pytest.raises(UserError):  # no silent overwrite of a run
        train(cfg, out)
    # 2 steps per epoch: warm-up over steps 0-1 (ratio 0.1), halved from step 2 (epoch 1) on.
    lrs = [float(r["lr"]) for r in _csv_rows(out)]
    assert lrs == pytest.approx([1e-4, 5.5e-4, 5e-4])
    last = train(cfg.replace("trainer", max_steps=4), out, resume=True)
    resumed = torch.load(last, map_location="cpu", weights_only=True)
    assert resumed["global_step"] == 4
    assert resumed["lr_schedulers"][0]["last_epoch"] == 4
    adam_steps = {int(s["step"]) for s in resumed["optimizer_states"][0]["state"].values()}
    assert adam_steps == {4}  # optimizer moments continued, not restarted
    assert [int(r["step"]) for r in _csv_rows(out)] == [0, 1, 2, 3]
    assert float(_csv_rows(out)[-1]["lr"]) == pytest.approx(5e-4)
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["last.ckpt"]
    # Export: fp16 safetensors that build_model loads, equal to the checkpoint up to fp16 rounding.
    path = export_weights(last, tmp_path / "w.safetensors")
    from safetensors.torch import load_file

    exported = load_file(path)
    assert all(v.dtype == torch.float16 for v in exported.values() if v.is_floating_point())
    model = build_model("light", weights=str(path))
    ref = {k.removeprefix("model."): v for k, v in resumed["state_dict"].items()}
    for k, v in model.state_dict().items():
        torch.testing.assert_close(v, ref[k].to(v.dtype), atol=1e-2, rtol=1e-3)
    # --init-weights: a new run starts from the exported weights (an LR of 1e-12 keeps them).
    fresh = cfg.replace("trainer", max_steps=1).replace("optim", lr=1e-12, warmup=0.0)
    with pytest.raises(UserError):
        train(fresh, tmp_path / "ft", init_weights=tmp_path / "missing.safetensors")
    ft = torch.load(train(fresh, tmp_path / "ft", init_weights=path), map_location="cpu", weights_only=True)
    for k, v in model.named_parameters():  # (buffers such as BatchNorm statistics move anyway)
        torch.testing.assert_close(ft["state_dict"][f"model.{k}"], v.detach(), atol=1e-6, rtol=0)


def test_weight_average_is_the_ema_of_the_raw_steps_and_is_exported(tmp_path):
    """trainer.ema_decay d: after steps w1, w2, w3 the average is w1, then d*w1 + (1-d)*w2, ...;
    checkpoints hold it as ``state_dict`` (so the export) and the raw weights for resuming."""
    from safetensors.torch import load_file

    cfg = TrainConfig.from_dict(_tiny_config(_write_images(tmp_path / "img"), samples_per_epoch=8,
                                             max_steps=3, ema_decay=0.5, checkpoint_every_n_steps=1,
                                             keep_checkpoints=3))
    out = tmp_path / "run"
    train(cfg, out, export_path=tmp_path / "w.safetensors")
    steps = [torch.load(out / "checkpoints" / f"step{i:07d}.ckpt", map_location="cpu", weights_only=True)
             for i in (1, 2, 3)]
    raw = [s["current_model_state"] for s in steps]
    avg = steps[-1]["state_dict"]
    exported = load_file(tmp_path / "w.safetensors")
    moved = 0
    for name, _ in AffineFormerModule({"variant": "light"}).named_parameters():
        expect = 0.25 * raw[0][name] + 0.25 * raw[1][name] + 0.5 * raw[2][name]
        torch.testing.assert_close(avg[name], expect, atol=1e-6, rtol=1e-5)
        half = exported[name.removeprefix("model.")].float()
        torch.testing.assert_close(half, expect, atol=2e-3, rtol=1e-3)
        moved += not torch.equal(raw[2][name], avg[name])
    assert moved > 10  # the raw weights did move away from their average
    # Resume: the raw weights continue (not the average) and the average keeps its history.
    resumed = torch.load(train(cfg.replace("trainer", max_steps=4), out, resume=True), map_location="cpu",
                         weights_only=True)
    assert resumed["global_step"] == 4 and int(resumed["averaging_state"]["n_averaged"]) == 4
    k = "model.refiner.net.0.weight"
    expect = 0.5 * avg[k] + 0.5 * resumed["current_model_state"][k]
    torch.testing.assert_close(resumed["state_dict"][k], expect)
    # A last.ckpt written when training ends (here: the epoch runs out) keeps the raw weights apart.
    at_end = cfg.replace("trainer", max_steps=-1, max_epochs=1, checkpoint_every_n_steps=100)
    end = torch.load(train(at_end, tmp_path / "epoch"), map_location="cpu", weights_only=True)
    assert end["global_step"] == 8 and not torch.equal(end["state_dict"][k], end["current_model_state"][k])
    with pytest.raises(UserError):
        TrainConfig.from_dict({"trainer": {"ema_decay": 1.0}})


def test_multi_gpu_runs_sync_batchnorm_single_and_cpu_runs_do_not():
    from affineformer.training.run import sync_batchnorm

    assert sync_batchnorm("gpu", object())  # a DDP strategy object
    assert not sync_batchnorm("gpu", "auto") and not sync_batchnorm("cpu", object())


def test_train_command_help_and_bad_config(tmp_path):
    from affineformer.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["train", "--help"])
    assert exc.value.code == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text("trainer: {max_step: 3}\n")
    assert main(["train", "--config", str(bad), "--output", str(tmp_path / "o")]) == 2
    assert main(["train", "--output", str(tmp_path / "o"), "--resume"]) == 2


@pytest.mark.slow
def test_ddp_two_processes_on_cpu(tmp_path):
    import yaml

    cfg = _tiny_config(_write_images(tmp_path / "img"), max_steps=3)
    config = tmp_path / "ddp.yaml"
    config.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-m", "affineformer.cli", "train", "--config", str(config), "--output", str(out),
         "--devices", "2", "--accelerator", "cpu"],
        capture_output=True, text=True, timeout=600, env=env,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    # PyTorch's SyncBatchNorm refuses CPU modules: a CPU run keeps per-process statistics and says so
    assert "BatchNorm statistics per process (PyTorch syncs BatchNorm on GPUs only) across 2 processes" in (
        proc.stdout + proc.stderr
    )
    state = torch.load(out / "checkpoints/last.ckpt", map_location="cpu", weights_only=True)
    assert state["global_step"] == 3
    assert [int(r["step"]) for r in _csv_rows(out)] == [0, 1, 2]
    # samples_per_epoch 4 over 2 ranks x batch 1: 2 steps per epoch, so the run reached epoch 1.
    assert state["epoch"] == 1
