# Stage 1 of the paper's main model, AffineFormer (full: ResNet-18-FPN, 256 channels, 4 blocks), on
# this project's 2-core CPU (issue 18), from random initialisation; later CPU stages continue from the
# exported file with --init-weights, as the light stages did, and scripts/gpu_train.sh continues from
# the shipped full file once it exists.
#   affineformer train --config configs/full-stage1-cpu.yaml --output runs/full-stage1 \
#     --precision bf16-mixed --max-minutes 65 --export-weights runs/full-stage1.safetensors
# One training step in bf16 takes 1.54 s at batch 1 and 320x320 (fp32 3.10 s; light 0.43 s;
# `python scripts/profile_train_step.py CONFIG`), so this stage runs at batch 2 and 256x256, the light
# variant's first-stage size, on the data of configs/synthetic-full-gpu.yaml (every training scene
# family, the photo homographies and their zoom tails) with the first stage's gentler viewpoints.
base: synthetic-full-gpu.yaml
data:
  batch_size: 2
  num_workers: 0
  samples_per_epoch: 400
  train:
    - type: synthetic            # procedural textures, every training family
      weight: 1.0
      length: 100000
      seed: 90
      size: [256, 256]
      difficulty: [0.0, 0.6]
      supersample: 2
      photometric: true
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: synthetic            # the same families textured with the training photos
      weight: 1.5
      optional: true
      length: 100000
      seed: 91
      size: [256, 256]
      difficulty: [0.0, 0.6]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      texture_split: all         # the list is already the training split
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: homography
      weight: 2.0
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [256, 256]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 30.0, scale: [0.7, 1.4], max_perspective: 0.15, max_translation: 1.0, min_overlap: 0.3}
  val:
    - type: synthetic
      length: 16
      seed: 12345
      size: [256, 256]
      difficulty: 0.4
      texture_split: val
optim:
  lr: 1.0e-3                     # from random initialisation, the light variant's first-stage rate
  warmup: 100
  milestones: [8, 12, 16, 20, 24]
  milestone_unit: epoch          # 200 steps per epoch: halved at step 1600, 2400, ...
trainer:
  ema_decay: 0.995               # the export is the moving average over about the last 200 steps
  val_every_n_steps: 400
