# AffineFormer (full) on MegaDepth: the paper's outdoor recipe (supplement, "Training settings").
# Total batch 8 = 8 GPUs x batch_size 1; LR 1e-3; 3-epoch linear warm-up; LR halved at epochs
# 8, 12, 16, 20, 24; 30 epochs; lambda1 = 1 (outdoor), lambda2 = 0.1.
# Data (LoFTR preprocessing, docs in affineformer.data): set MEGADEPTH_ROOT to the folder holding the
# D2-Net undistorted images / depth and MEGADEPTH_INDEX to the folder with scene_info_0.1_0.7/ and
# scene_info_val_1500/.
#   affineformer train --config configs/megadepth-full.yaml --output runs/megadepth-full --devices 8
model:
  variant: full
data:
  batch_size: 1                  # per GPU
  num_workers: 4
  pin_memory: true
  train:
    - type: megadepth
      root: ${MEGADEPTH_ROOT}
      scene_info: ${MEGADEPTH_INDEX}/scene_info_0.1_0.7
      min_overlap: 0.1
      max_overlap: 0.7
      img_resize: 832            # longest side (ASpanFormer / EfficientLoFTR training size)
      df: 8
      img_padding: true          # zero-padded to an 832 x 832 square, masked
      samples_per_scene: 100     # scene-balanced epoch, as LoFTR
  val:
    - type: megadepth
      root: ${MEGADEPTH_ROOT}
      scene_info: ${MEGADEPTH_INDEX}/scene_info_val_1500
      img_resize: 832
      df: 8
      img_padding: true
loss:
  lambda_cs: 1.0
  lambda_flow: 0.1
optim:
  lr: 1.0e-3
  weight_decay: 0.1
  warmup: 3
  warmup_unit: epoch
  warmup_start_ratio: 0.1
  milestones: [8, 12, 16, 20, 24]
  milestone_unit: epoch
  gamma: 0.5
  interval: step                 # linear warm-up per step, halving at the epoch boundaries
trainer:
  max_epochs: 30
  accelerator: gpu
  devices: 8
  precision: auto                # bf16-mixed on GPU
  gradient_clip_val: 0.5
  log_every_n_steps: 5
  checkpoint_every_n_steps: 2000
  keep_checkpoints: 5
  limit_val_batches: 1.0
  tensorboard: true
