# Stage 5 of the AffineFormer-L weights (docs/weights.md): the stage-3 data, resolution and learning
# rate, continued from the stage-3 weights with a fresh optimizer, new scene seeds, and an exponential
# moving average of the weights (trainer.ema_decay) that the checkpoints and the export hold. Stage 4
# showed why: at batch 1 the raw weights random-walk from step to step (the refiner's output bias moved
# by a third in the last 30 steps of stage 4, and its refined matches by up to 1 px), so a run's last
# raw step is a noisy sample of what it learned:
#   affineformer train --config configs/synthetic-light-stage5.yaml --output runs/stage5 \
#     --init-weights runs/stage3.safetensors --max-minutes N
# Shipped on 2026-12-14: 2901 steps in 88 minutes, chosen on validation pairs over stage 3 (docs/weights.md).
base: synthetic-light-stage3.yaml   # everything not restated here (lists are restated whole)
data:
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 20
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 21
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
  seed: 5
  ema_decay: 0.999               # averages over about the last 1000 steps
