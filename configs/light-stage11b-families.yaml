# Stage 11b of the AffineFormer-L weights (issues 18 and 16): stage 11 without the real source, the
# branch that docs/design.md "Real footage in training" round 4 prescribes if the control (stage 10c)
# charges the synthetic losses of stages 9 and 10 to the real source: stage 7's five sources, the
# rendered ones drawn from every training scene family (room, clutter, street; plaza held back).
#   affineformer train --config configs/light-stage11b-families.yaml --output runs/stage11b \
#     --init-weights src/affineformer/weights/affineformer-light.safetensors --precision bf16-mixed --max-minutes N
base: synthetic-light-stage7.yaml   # everything not restated here (lists are restated whole)
data:
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 90
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 91
      size: [384, 384]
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
  seed: 11
  ema_decay: 0.999
optim:
  lr: 1.25e-4                    # stage 7's rate, halved after 1500 steps
  milestones: [1500]
  milestone_unit: step
