# GPU variant of the shipped recipe's last stage (scripts/gpu_train.sh, which starts from the shipped
# weights): larger batch, rendering in data-loader workers, the data of
# configs/synthetic-light-stage3.yaml (full viewpoint range, large translations between views).
model:
  variant: light
data:
  batch_size: 16
  num_workers: 12
  samples_per_epoch: 3200
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 0
      size: [320, 320]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 1
      size: [320, 320]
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
      size: [320, 320]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.5, 2.0], max_perspective: 0.25, max_translation: 1.0, min_overlap: 0.3}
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
  lr: 5.0e-4
  weight_decay: 0.1
  warmup: 20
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
  ema_decay: 0.995               # moving average of the weights over about the last 200 steps (docs/weights.md, stage 5);
                                 # shorter than the CPU stages' 0.999 because a 9-minute GPU run has only a few hundred steps
