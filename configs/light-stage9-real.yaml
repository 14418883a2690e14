# Stage 9 of the AffineFormer-L weights (docs/weights.md "Stage 9"): the shipped stage-7 file continued
# with real footage and every training photo, so that the model sees real blur, clutter and lighting in
# 3D and more appearance variety than the 16 permissive photos gave it.
#   - real footage: the `train` scenes of affineformer.data.real (today dlib's BoBoT table video,
#     CC-BY-SA), supervised by their COLMAP tracks (coarse, fine at the tracks, flow from the nearest
#     track) plus L_epi on matches without a track;
#   - the photo sources read the whole training list `train.txt` (42 photos, 26 of them copyleft:
#     GPL / CC-BY-SA), not `train-permissive.txt` (16): with share-alike footage in the mix anyway,
#     the weights' licence note covers both (docs/weights.md);
#   - bf16 autocast on this CPU's AMX units (geometry and losses stay fp32, issue 17).
# Build the real train scene first: python scripts/build_real_benchmark.py --only dlib-bobot-table
#   affineformer train --config configs/light-stage9-real.yaml --output runs/stage9 \
#     --init-weights src/affineformer/weights/affineformer-light.safetensors --precision bf16-mixed --max-minutes N
base: synthetic-light-stage7.yaml   # everything not restated here (lists are restated whole)
data:
  train:
    - type: synthetic            # procedural textures: no download needed
      weight: 0.5
      length: 100000
      seed: 60
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
    - type: synthetic            # the same scenes textured with the training photos
      weight: 1.0
      optional: true
      length: 100000
      seed: 61
      size: [384, 384]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train.txt
      texture_split: all         # the list is already the training split
    - type: homography
      weight: 2.0
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train.txt
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.5, 2.0], max_perspective: 0.25, max_translation: 1.0, min_overlap: 0.3}
    - type: homography           # the tail: strong zoom in
      weight: 0.25
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train.txt
      size: [384, 384]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [1.4, 2.2], max_perspective: 0.3, max_translation: 0.6, min_overlap: 0.25}
    - type: homography           # the tail: strong zoom out
      weight: 0.25
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train.txt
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
loss:
  lambda_epi: 0.1                # a tenth of L_f: one direction, on matches no track supervises
trainer:
  seed: 9
  ema_decay: 0.999
optim:
  lr: 1.25e-4                    # stage 7's rate, halved after 1500 steps
  milestones: [1500]
  milestone_unit: step
