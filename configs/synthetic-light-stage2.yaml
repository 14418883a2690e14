# Stage 2 of the shipped AffineFormer-L weights (docs/weights.md): continue from the stage-1
# weights (configs/synthetic-light.yaml) with a fresh optimizer, on the full viewpoint range of the
# evaluation benchmarks (homographies up to 50 deg rotation, x2 scale, perspective 0.25; synthetic
# scenes up to difficulty 1) and more weight on the photo homographies:
#   affineformer train --config configs/synthetic-light-stage2.yaml --output runs/stage2 \
#     --init-weights runs/stage1.safetensors --max-steps 1160
# scripts/train_default_light.sh runs all stages from scratch.
model:
  variant: light
data:
  batch_size: 2
  num_workers: 0
  samples_per_epoch: 400
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 0
      size: [256, 256]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 1
      size: [256, 256]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      texture_split: all         # the list is already the training split
    - type: homography
      weight: 2.0
      optional: true
      # the manifest's training split without copyleft licences (docs/weights.md)
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [256, 256]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.5, 2.0], max_perspective: 0.25, min_overlap: 0.3}
  val:
    - type: synthetic
      length: 16
      seed: 12345
      size: [256, 256]
      difficulty: 0.4
      texture_split: val
loss:
  lambda_cs: 1.0
  lambda_flow: 0.1
  fine_max_matches: 512
  fine_min_gt: 128
optim:
  lr: 5.0e-4
  weight_decay: 0.1
  warmup: 20
  warmup_unit: step
  warmup_start_ratio: 0.1
  milestones: [10, 14, 18]
  milestone_unit: epoch
  gamma: 0.5
  interval: step
trainer:
  max_epochs: 30
  seed: 1
  progress_bar: false
  accelerator: auto
  devices: 1
  precision: auto                # fp32 on CPU, bf16-mixed on GPU
  gradient_clip_val: 0.5
  log_every_n_steps: 5
  checkpoint_every_n_steps: 20
  keep_checkpoints: 2
  val_every_n_steps: 200
  limit_val_batches: 8
