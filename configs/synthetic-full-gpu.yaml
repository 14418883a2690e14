# One prepared GPU session for the paper's main model, AffineFormer (full: ResNet-18-FPN, 256
# channels, 4 blocks), which ships a CPU training stage (issue 18): `scripts/gpu_train.sh OUT 9
# configs/synthetic-full-gpu.yaml` continues from src/affineformer/weights/affineformer-full.safetensors
# (from random initialisation where that file is missing).
# Data: the light recipe's sources on every training scene family (room, clutter, street:
# affineformer.data.scene_families; never the held-back plaza) plus the photo homographies and their
# zoom tails. Batch 16 at 320x320 with rendering in 12 data-loader workers; bf16 on the GPU.
# Test it on the CPU first (a few steps): scripts/gpu_train.sh /tmp/gpu-full 0.3 configs/synthetic-full-gpu.yaml
base: synthetic-light-gpu.yaml
model:
  variant: full
data:
  train:
    - type: synthetic            # procedural textures, every training family
      weight: 1.0
      length: 100000
      seed: 80
      size: [320, 320]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: synthetic            # the same families textured with the training photos
      weight: 1.5
      optional: true
      length: 100000
      seed: 81
      size: [320, 320]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      texture_split: all         # the list is already the training split
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: homography
      weight: 2.0
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [320, 320]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.5, 2.0], max_perspective: 0.25, max_translation: 1.0, min_overlap: 0.3}
    - type: homography           # the tails: strong zoom in and out
      weight: 0.5
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [320, 320]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.45, 2.2], max_perspective: 0.3, max_translation: 0.6, min_overlap: 0.25}
loss:
  cs_units: normalized           # the full line's unit of L_cs (docs/design.md "Full weights on the CPU")
optim:
  lr: 1.0e-3                     # from random initialisation (the LoFTR-family rate for batch 8-16)
  warmup: 100
trainer:
  ema_decay: 0.995
