# Stage 10 of the AffineFormer-L weights (docs/weights.md "Stage 10"): stage 9 again with the two
# changes aimed at what failed it (photo homographies of stream 777 fell 87.3 -> 82.9 AUC@3px, and
# the rendered validation flow NLL rose 5.03 -> 6.00 as training went on):
#   - the photo sources read the 16 permissive training photos (`train-permissive.txt`, as stages 2-7)
#     instead of all 42: the photo-homography validation pairs are drawn from those 16, and stage 9
#     spread the photo samples over 42;
#   - real footage does not supervise the flow head (`flow: false`): the flow read from the nearest
#     track within 8 px is rougher than a depth warp; its coarse, fine and L_epi terms stay.
# Everything else as stage 9: the real source at weight 1 of 5, new seeds, bf16 autocast on the CPU.
# Build the real train scene first: python scripts/build_real_benchmark.py --only dlib-bobot-table
#   affineformer train --config configs/light-stage10-real.yaml --output runs/stage10 \
#     --init-weights src/affineformer/weights/affineformer-light.safetensors --precision bf16-mixed --max-minutes N
base: synthetic-light-stage7.yaml   # everything not restated here (lists are restated whole)
data:
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 70
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 71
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
    - type: real                 # real footage, COLMAP tracks (not optional: this stage is about it)
      weight: 1.0
      root: ${AFFINEFORMER_REAL:-~/.cache/affineformer/real}
      size: [384, 288]
      zoom: [1.0, 1.5]
      length: 10000
      photometric: true
      flow: false                # no L_flow from tracks
loss:
  lambda_epi: 0.1                # a tenth of L_f: one direction, on matches no track supervises
trainer:
  seed: 10
  ema_decay: 0.999
optim:
  lr: 1.25e-4                    # stage 7's rate, halved after 1500 steps
  milestones: [1500]
  milestone_unit: step
