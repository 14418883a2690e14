# Stage 8 of the AffineFormer-L weights (docs/weights.md): stage 5's data with new scene seeds, stage 7's
# halved learning rate, and the refiner trained with the four passes it runs at inference
# (model.fine_iterations: the fine loss is taken on the output of the last pass, gradients flow through
# all four), continued from the shipped stage-5 file with a fresh optimizer:
#   affineformer train --config configs/synthetic-light-stage8.yaml --output runs/stage8 \
#     --init-weights runs/stage5.safetensors --max-minutes N   (the stage-5 export)
# Tried on 2026-12-15 (1716 steps in 75 minutes, sharing the CPU) and not kept: 71.8 on the validation
# pairs with its own calibration (0.05 / four passes / homography prewarp) against 74.8 needed
# (docs/weights.md, "Stage 8").
base: synthetic-light-stage5.yaml   # everything not restated here (lists are restated whole)
model:
  fine_iterations: 4
data:
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 50
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 51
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
trainer:
  seed: 8
  ema_decay: 0.999               # averages over about the last 1000 steps
optim:
  lr: 1.25e-4                    # stage 7's, half of stages 3, 5 and 6
  milestones: [1700]
  milestone_unit: step
