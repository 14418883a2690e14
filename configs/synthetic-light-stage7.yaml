# Stage 7 of the AffineFormer-L weights (docs/weights.md): stage 5 continued from the shipped stage-5
# weights with a fresh optimizer, new seeds, stage 6's two tail sources (strong zoom in / out with
# rotations up to 50 degrees) at half of stage 6's weight (0.25 each, the main homography source back
# at 2.0), and half the learning rate, halved again after 1700 steps. Why: stage 6 helped some hard
# pairs but lost precision elsewhere (docs/weights.md, "Stage 6"); a fine-tuning run from good weights
# should move them less.
#   affineformer train --config configs/synthetic-light-stage7.yaml --output runs/stage7 \
#     --init-weights runs/stage5.safetensors --max-minutes N   (the stage-5 export)
# Run on 2026-12-15 (4188 steps in 105 minutes). Not kept at first: its best score without prewarp
# (67.9) missed the margin fixed before the run. Judged again with the prewarp under a rule fixed
# beforehand (0.01 / four passes / homography prewarp: 75.9 against the stage-5 file's 73.8), it is
# the shipped file since 2026-12-15 (docs/weights.md, "Stage 7").
base: synthetic-light-stage5.yaml   # everything not restated here (lists are restated whole)
data:
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 40
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 41
      size: [384, 384]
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
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.5, 2.0], max_perspective: 0.25, max_translation: 1.0, min_overlap: 0.3}
    - type: homography           # the tail: strong zoom in
      weight: 0.25
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [1.4, 2.2], max_perspective: 0.3, max_translation: 0.6, min_overlap: 0.25}
    - type: homography           # the tail: strong zoom out
      weight: 0.25
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.45, 0.71], max_perspective: 0.3, max_translation: 0.6, min_overlap: 0.25}
trainer:
  seed: 7
  ema_decay: 0.999               # averages over about the last 1000 steps
optim:
  lr: 1.25e-4                    # half of stages 3, 5 and 6
  milestones: [1700]
  milestone_unit: step
