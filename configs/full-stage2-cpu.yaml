# Stage 2 of the paper's main model on this project's 2-core CPU (issue 18): continues stage 1's
# exported moving average (runs/full-stage1.safetensors, 1387 steps from random initialisation) on
# the same data with new scene seeds, at a lower rate: stage 1's focal loss had flattened at lr 1e-3
# (training median 2.82 -> 2.76 over its last 600 steps), and LoFTR's rate scaled linearly to batch 2
# (6e-3 x 2 / 64) is about 2e-4.
#   affineformer train --config configs/full-stage2-cpu.yaml --output runs/full-stage2 \
#     --init-weights runs/full-stage1.safetensors --precision bf16-mixed --max-minutes 105 \
#     --export-weights runs/full-stage2.safetensors
base: synthetic-full-gpu.yaml
data:
  batch_size: 2
  num_workers: 0
  samples_per_epoch: 400
  train:
    - type: synthetic            # procedural textures, every training family
      weight: 1.0
      length: 100000
      seed: 92
      size: [256, 256]
      difficulty: [0.0, 0.6]
      supersample: 2
      photometric: true
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: synthetic            # the same families textured with the training photos
      weight: 1.5
      optional: true
      length: 100000
      seed: 93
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
  lr: 3.0e-4                     # a continued stage: below stage 1's 1e-3 (see the header)
  warmup: 20
  milestones: [10]
  milestone_unit: epoch          # 200 steps per epoch: halved at step 2000 of this stage
trainer:
  ema_decay: 0.995               # the export is the moving average over about the last 200 steps
  val_every_n_steps: 400
