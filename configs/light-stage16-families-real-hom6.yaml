# Stage 16 of the AffineFormer-L weights (issues 16 and 18, docs/design.md "Real footage in training",
# round 12): the shipped v2 file (0.5 x stage 13 + 0.5 x stage 15) continued with a mixture between
# stage 13's and stage 15's: the plain photo homographies at 6.0 (13: 4.0, 15: 8.0), the zoom tails at
# 0.5 each, the real source at 0.5 (1 in 18; 13: 1 in 14, 15: 1 in 22), stage 15's rate, new seeds.
# Weights: 0.5 + 1.0 synthetic, 6.0 + 0.5 + 0.5 homographies, 0.5 real.
# Build the real train scene first: python scripts/build_real_benchmark.py --only dlib-bobot-table
#   affineformer train --config configs/light-stage16-families-real-hom6.yaml --output runs/stage16 \
#     --init-weights src/affineformer/weights/affineformer-light.safetensors --precision bf16-mixed --max-minutes N
base: synthetic-light-stage7.yaml   # everything not restated here (lists are restated whole)
data:
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 160
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 161
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      texture_split: all         # the list is already the training split
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: homography
      weight: 6.0
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.5, 2.0], max_perspective: 0.25, max_translation: 1.0, min_overlap: 0.3}
    - type: homography           # the tail: strong zoom in
      weight: 0.5
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [1.4, 2.2], max_perspective: 0.3, max_translation: 0.6, min_overlap: 0.25}
    - type: homography           # the tail: strong zoom out
      weight: 0.5
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.45, 0.71], max_perspective: 0.3, max_translation: 0.6, min_overlap: 0.25}
    - type: real                 # real footage, COLMAP tracks, at a low weight (about 1 sample in 18)
      weight: 0.5
      root: ${AFFINEFORMER_REAL:-~/.cache/affineformer/real}
      size: [384, 288]
      zoom: [1.0, 1.5]
      length: 10000
      photometric: true
      flow: false                # no L_flow from tracks (stage 10's choice)
loss:
  lambda_epi: 0.1                # a tenth of L_f: one direction, on matches no track supervises
trainer:
  seed: 16
  ema_decay: 0.999
optim:
  lr: 3.125e-5                   # stage 15's rate (a continuation of v2), halved after 1500 steps
  milestones: [1500]
  milestone_unit: step
