# Stage 10c, the control of stage 10 (issue 16, docs/design.md "Real footage in training", round 4):
# stage 10 with the real source removed and nothing else changed (stage 7's five sources on the 16
# permissive photos, bf16 autocast, lr 1.25e-4 halved after 1500 steps, moving average 0.999, new
# seeds). Stages 9 and 10 lost 4-6 points on the synthetic validation sets and their rendered
# validation focal loss rose from the first logged step; stage 7 (the same sources, fp32) fell. If
# this run's focal loss rises too, the cause is bf16 training (or continuing from a converged file),
# not the real footage.
#   affineformer train --config configs/light-stage10c-control.yaml --output runs/stage10c \
#     --init-weights src/affineformer/weights/affineformer-light.safetensors --precision bf16-mixed --max-minutes N
base: synthetic-light-stage7.yaml   # everything not restated here (lists are restated whole)
data:
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 80
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 81
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      texture_split: all         # the list is already the training split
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
