# GPU variant of synthetic-light.yaml (scripts/gpu_train.sh): larger batch and resolution, rendering in
# data-loader workers. Same data and losses.
# AffineFormer-L on synthetic 3D scenes (exact depth and poses, procedural textures) mixed with
# random homographies of photographs; small enough for a CPU:
#   affineformer train --config configs/synthetic-light.yaml --output runs/synth --max-steps 40
# The photo parts read the permissive training split (train-permissive.txt) of the photos in
# ${AFFINEFORMER_PHOTOS} (default
# ~/.cache/affineformer/photos, what scripts/fetch_training_photos.py writes); it is optional: without
# the photos the run trains on the synthetic scenes alone.
model:
  variant: light
data:
  batch_size: 16
  num_workers: 12
  samples_per_epoch: 3200
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 1.0
      length: 100000
      seed: 0
      size: [320, 320]
      difficulty: [0.0, 0.6]
      supersample: 2
      photometric: true
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 1
      size: [320, 320]
      difficulty: [0.0, 0.6]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      texture_split: all         # the list is already the training split
    - type: homography
      weight: 1.0
      optional: true
      # the manifest's training split without copyleft licences (docs/weights.md)
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [320, 320]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 20.0, scale: [0.8, 1.25], max_perspective: 0.1}
  val:
    - type: synthetic
      length: 16
      seed: 12345
      size: [320, 320]
      difficulty: 0.4
      texture_split: val
loss:
  lambda_cs: 1.0
  lambda_flow: 0.1
  fine_max_matches: 512
  fine_min_gt: 128
optim:
  lr: 1.0e-3
  weight_decay: 0.1
  warmup: 10
  warmup_unit: step
  warmup_start_ratio: 0.1
  milestones: [8, 12, 16, 20, 24]
  milestone_unit: epoch
  gamma: 0.5
  interval: step
trainer:
  max_epochs: 30
  accelerator: auto
  devices: 1
  precision: auto                # fp32 on CPU, bf16-mixed on GPU
  gradient_clip_val: 0.5
  log_every_n_steps: 5
  checkpoint_every_n_steps: 20
  keep_checkpoints: 2
  val_every_n_steps: 200
  limit_val_batches: 8
