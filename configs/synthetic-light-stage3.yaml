# Stage 3 of the shipped AffineFormer-L weights (docs/weights.md): the stage-2 data at a larger
# resolution (384x384, batch 1) late in training, so that the 1/8 grid (48x48 cells) and the dual
# softmax see image sizes closer to those of use (the synthetic benchmarks are 512x384), and photo
# homographies with large translations (up to the half image size, as between real photos; stages 1
# and 2 kept the two views' centres within 0.1 image sizes):
#   affineformer train --config configs/synthetic-light-stage3.yaml --output runs/stage3 \
#     --init-weights runs/stage2.safetensors --max-steps N
# scripts/train_default_light.sh runs all stages from scratch.
base: synthetic-light-stage2.yaml   # everything not restated here (lists are restated whole)
data:
  batch_size: 1
  val_batch_size: 2
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 0
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 1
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
  lr: 2.5e-4
  milestones: [100]
trainer:
  seed: 2
