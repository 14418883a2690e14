# Stage 13 of the AffineFormer-L weights (issues 16 and 18, docs/design.md "Real footage in training",
# round 7): stage 12 continued from its exported moving average (real val +3.0 AUC@10 against the
# shipped file, photo homographies -2.8) with the photo-homography sources at twice their weight
# (what the real source cost in stages 9, 10 and 12), the real source kept at 0.5, half stage 12's
# rate, new seeds. Weights: 0.5 + 1.0 synthetic, 4.0 + 0.5 + 0.5 homographies, 0.5 real (1 in 14).
# Build the real train scene first: python scripts/build_real_benchmark.py --only dlib-bobot-table
#   affineformer train --config configs/light-stage13-families-real-hom.yaml --output runs/stage13 \
#     --init-weights runs/stage12/affineformer-light-stage12.safetensors --precision bf16-mixed --max-minutes N
base: synthetic-light-stage7.yaml   # everything not restated here (lists are restated whole)
data:
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 130
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 131
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      texture_split: all         # the list is already the training split
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: homography
      weight: 4.0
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
    - type: real                 # real footage, COLMAP tracks, at a low weight (about 1 sample in 14)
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
  seed: 13
  ema_decay: 0.999
optim:
  lr: 6.25e-5                    # half stage 12's rate (a continuation), halved after 1500 steps
  milestones: [1500]
  milestone_unit: step
