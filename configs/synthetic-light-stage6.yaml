# Stage 6 of the AffineFormer-L weights (docs/weights.md): stage 5 continued from the shipped stage-5
# weights with a fresh optimizer and new seeds, plus two homography sources that draw only the tails
# the shipped weights fail on (docs/weights.md, "per pair"): strong zoom in or out (x1.4-x2.2) with
# rotations up to 50 degrees and perspective up to 0.3. With one log-uniform scale range those pairs
# are rare: |angle| > 40 (20 %) with a zoom beyond x1.8 either way (15 %) is about 3 % of the main
# source's draws, fewer after its overlap check.
#   affineformer train --config configs/synthetic-light-stage6.yaml --output runs/stage6 \
#     --init-weights runs/stage5.safetensors --max-minutes N   (the stage-5 export)
# Tried on 2026-12-14 (3329 steps in 100 minutes) and not kept: a tie with stage 5 on the validation
# pairs, worse on the homography benchmarks measured afterwards (docs/weights.md, "Stage 6").
base: synthetic-light-stage5.yaml   # everything not restated here (lists are restated whole)
data:
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 30
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 31
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      texture_split: all         # the list is already the training split
    - type: homography
      weight: 1.5
      optional: true
      # the manifest's training split without copyleft licences (docs/weights.md)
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
trainer:
  seed: 6
  ema_decay: 0.999               # averages over about the last 1000 steps
