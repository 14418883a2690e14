# AffineFormer (full) on ScanNet: the paper's indoor recipe (supplement, "Training settings").
# Total batch 32 = 8 GPUs x batch_size 4; LR 3e-3; 1-epoch linear warm-up (from 0, LoFTR indoor);
# LR halved at epochs 3, 6, ..., 27; 30 epochs; lambda1 = 5 (indoor), lambda2 = 0.1; 640 x 480.
# Data: set SCANNET_ROOT (folder of scene%04d_%02d/ with color, depth, pose) and SCANNET_INDEX
# (LoFTR's scannet_indices: scene_data/train/*.npz, intrinsics.npz).
#   affineformer train --config configs/scannet-full.yaml --output runs/scannet-full --devices 8
model:
  variant: full
data:
  batch_size: 4                  # per GPU
  num_workers: 4
  pin_memory: true
  train:
    - type: scannet
      root: ${SCANNET_ROOT}
      index: ${SCANNET_INDEX}/scene_data/train
      intrinsics: ${SCANNET_INDEX}/intrinsics.npz
      img_resize: [640, 480]
      min_score: 0.4
      samples_per_scene: 200     # scene-balanced epoch, as LoFTR
loss:
  lambda_cs: 5.0
  lambda_flow: 0.1
optim:
  lr: 3.0e-3
  weight_decay: 0.1
  warmup: 1
  warmup_unit: epoch
  warmup_start_ratio: 0.0
  milestones: [3, 6, 9, 12, 15, 18, 21, 24, 27]
  milestone_unit: epoch
  gamma: 0.5
  interval: step
trainer:
  max_epochs: 30
  accelerator: gpu
  devices: 8
  precision: auto
  gradient_clip_val: 0.5
  log_every_n_steps: 5
  checkpoint_every_n_steps: 2000
  keep_checkpoints: 5
  tensorboard: true
