# Stage 4 candidate for the AffineFormer-L weights (docs/weights.md): the stage-3 data and resolution,
# continued from the stage-3 export with a fresh optimizer at a lower learning rate (1.5e-4; the
# stage-3 loss was still falling at its end) and new scene seeds, so the pairs are new ones:
#   affineformer train --config configs/synthetic-light-stage4.yaml --output runs/stage4 \
#     --init-weights runs/stage3.safetensors --max-steps N
# Tried on 2026-12-14 (3170 steps): its validation score was lower than stage 3's, so the shipped
# weights stay at stage 3 (docs/weights.md); kept as the next stage to try with changes.
base: synthetic-light-stage3.yaml   # everything not restated here (lists are restated whole)
data:
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 10
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 11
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
optim:
  lr: 1.5e-4
trainer:
  seed: 3
