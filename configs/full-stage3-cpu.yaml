# Stage 3 of the paper's main model on this project's 2-core CPU (issue 18): continues the shipped
# full file (src/affineformer/weights/affineformer-full.safetensors, stage 1 + 2b, 2801 steps) with
# stage 2b's recipe (L_cs in normalised units, lr 3e-4), new scene seeds, and the second photo
# collection (v2-train.txt, 52 mvtb-data photos, MIT) beside the 16 permissive v1 photos, both as scene
# textures and as homography sources: 68 training photos instead of 16. Stage 2b's validation focal
# loss was still falling (1.404 -> 1.334 over its last 214 steps). The rate halves at step 1600.
#   affineformer train --config configs/full-stage3-cpu.yaml --output runs/full-stage3 \
#     --init-weights src/affineformer/weights/affineformer-full.safetensors --precision bf16-mixed \
#     --max-minutes 110 --export-weights runs/full-stage3.safetensors
# Rule, written before the run ended (docs/design.md "Full weights on the CPU", stage 3): the export
# replaces the shipped full file if
#   python scripts/validate_weights.py runs/full-stage3.safetensors --baseline \
#     src/affineformer/weights/affineformer-full.safetensors --pose-pairs 24 --homography-pairs 12 \
#     --pose-slack 1.0 --homography-slack 1.0
# passes: real val pose AUC@10 >= +1.0 over the shipped full file (48.2), rendered pose AUC@10 (36.1)
# and photo-homography AUC@3px (47.9) at most 1.0 lower. Otherwise it is discarded.
base: full-stage2b-cpu.yaml
data:
  train:
    - type: synthetic            # procedural textures, every training family
      weight: 1.0
      length: 100000
      seed: 94
      size: [256, 256]
      difficulty: [0.0, 0.6]
      supersample: 2
      photometric: true
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: synthetic            # the same families textured with the v1 permissive photos
      weight: 0.5
      optional: true
      length: 100000
      seed: 95
      size: [256, 256]
      difficulty: [0.0, 0.6]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      texture_split: all         # the list is already the training split
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: synthetic            # the same families textured with the v2 photos (mvtb-data)
      weight: 1.0
      optional: true
      length: 100000
      seed: 96
      size: [256, 256]
      difficulty: [0.0, 0.6]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/v2-train.txt
      texture_split: all
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: homography           # v1 permissive photos
      weight: 0.7
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [256, 256]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 30.0, scale: [0.7, 1.4], max_perspective: 0.15, max_translation: 1.0, min_overlap: 0.3}
    - type: homography           # v2 photos (mvtb-data)
      weight: 1.3
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/v2-train.txt
      size: [256, 256]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 30.0, scale: [0.7, 1.4], max_perspective: 0.15, max_translation: 1.0, min_overlap: 0.3}
optim:
  lr: 3.0e-4
  warmup: 20
  milestones: [8]
  milestone_unit: epoch          # 200 steps per epoch: halved at step 1600 of this stage
