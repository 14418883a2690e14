# Stage 19 of the AffineFormer-L weights (issues 16 and 18, docs/design.md "Real footage in training",
# round 18): stage 17's recipe unchanged (as stage 18), new seeds (190-192, 19), continued from the shipped
# stage-17 file. Round 18 differs from round 17 in the judgement only: the candidate's threshold and
# confidence map are refitted on the same pairs as the shipped file's before the comparison.
# Build the real train scene first: python scripts/build_real_benchmark.py --only dlib-bobot-table
#   affineformer train --config configs/light-stage19-continued.yaml --output runs/stage19 \
#     --init-weights src/affineformer/weights/affineformer-light.safetensors --precision auto \
#     --max-minutes 85 --export-weights runs/stage19.safetensors
base: synthetic-light-stage7.yaml   # everything not restated here (lists are restated whole)
data:
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 190
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: synthetic            # the same scenes textured with the v1 permissive photos
      weight: 0.3333
      optional: true
      length: 100000
      seed: 191
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      texture_split: all         # the list is already the training split
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: synthetic            # the same scenes textured with the v2 photos
      weight: 0.6667
      optional: true
      length: 100000
      seed: 192
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/v2-train.txt
      texture_split: all         # the list is already the training split
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: homography
      weight: 2.0
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.5, 2.0], max_perspective: 0.25, max_translation: 1.0, min_overlap: 0.3}
    - type: homography
      weight: 4.0
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/v2-train.txt
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.5, 2.0], max_perspective: 0.25, max_translation: 1.0, min_overlap: 0.3}
    - type: homography           # the tail: strong zoom in
      weight: 0.1667
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [1.4, 2.2], max_perspective: 0.3, max_translation: 0.6, min_overlap: 0.25}
    - type: homography           # the tail: strong zoom in
      weight: 0.3333
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/v2-train.txt
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [1.4, 2.2], max_perspective: 0.3, max_translation: 0.6, min_overlap: 0.25}
    - type: homography           # the tail: strong zoom out
      weight: 0.1667
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.45, 0.71], max_perspective: 0.3, max_translation: 0.6, min_overlap: 0.25}
    - type: homography           # the tail: strong zoom out
      weight: 0.3333
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/v2-train.txt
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
  cs_units: normalized           # the paper's lambda1 = 1 on positions / max(H8, W8) (READING_NOTES 11)
  lambda_epi: 0.1                # a tenth of L_f: one direction, on matches no track supervises
trainer:
  seed: 19
  ema_decay: 0.999
optim:
  lr: 3.125e-5                   # stage 17's rate and schedule, halved after 1500 steps
  milestones: [1500]
  milestone_unit: step
