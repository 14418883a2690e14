# Stage 4 of the paper's main model on a 2-core CPU (issue 18; prepared on 2026-12-25, not yet run):
# continues the shipped full file (stage 3 + its round-1 inference defaults, 4966 steps) with what
# the light line learned from: wider viewpoints (difficulty 0-1 instead of 0-0.6), light stage 16's
# wider photo homographies (up to 50 deg, x0.5-x2), and the real training footage with its COLMAP
# tracks and the epipolar loss (the `real` source, about 1 sample in 14), beside the v1 and v2
# photos as textures. The rate continues stage 3's halved one (1.5e-4) and halves again at step 1500.
# Stage 3's validation focal loss was still falling (0.998 -> 0.976 over its last 165 steps).
# Build the real train scene first: python scripts/build_real_benchmark.py --only dlib-bobot-table
#   affineformer train --config configs/full-stage4-cpu.yaml --output runs/full-stage4 \
#     --init-weights src/affineformer/weights/affineformer-full.safetensors --precision bf16-mixed \
#     --max-minutes 110 --export-weights runs/full-stage4.safetensors
# (--precision 32-true where the CPU has no bf16 units: each step then costs about twice as much.)
# Rule, written before the run (docs/design.md "Full weights on the CPU", stage 4): the export, with
# the shipped full file's inference defaults written into it by the script, replaces the shipped
# tensors if
#   python scripts/validate_weights.py runs/full-stage4.safetensors --baseline \
#     src/affineformer/weights/affineformer-full.safetensors --pose-pairs 24 --homography-pairs 12 \
#     --pose-slack 1.0 --homography-slack 1.0
# passes: real val pose AUC@10 at least +1.0 over the shipped full file, rendered pose AUC@10 and
# photo-homography AUC@3px at most 1.0 lower. If it does, scripts/calibrate_confidence.py --variant
# full --write refits the confidence map on the new tensors and the README tables are rerun with
# scripts/rerun_readme_tables.sh before the file is copied into the package.
base: full-stage2b-cpu.yaml
data:
  train:
    - type: synthetic            # procedural textures, every training family
      weight: 0.7
      length: 100000
      seed: 140
      size: [256, 256]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: synthetic            # the same families textured with the v1 permissive photos
      weight: 0.5
      optional: true
      length: 100000
      seed: 141
      size: [256, 256]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      texture_split: all         # the list is already the training split
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: synthetic            # the same families textured with the v2 photos (mvtb-data)
      weight: 1.0
      optional: true
      length: 100000
      seed: 142
      size: [256, 256]
      difficulty: [0.0, 1.0]
      supersample: 2
      photometric: true
      texture_dir: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/v2-train.txt
      texture_split: all
      family: {room: 1.0, clutter: 1.0, street: 1.0}
    - type: homography           # v1 permissive photos, light stage 16's wider homographies
      weight: 0.7
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/train-permissive.txt
      size: [256, 256]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.5, 2.0], max_perspective: 0.25, max_translation: 1.0, min_overlap: 0.3}
    - type: homography           # v2 photos (mvtb-data)
      weight: 1.3
      optional: true
      file_list: ${AFFINEFORMER_PHOTOS:-~/.cache/affineformer/photos}/v2-train.txt
      size: [256, 256]
      length: 10000
      crop_scale: [1.0, 3.0]
      homography: {max_angle: 50.0, scale: [0.5, 2.0], max_perspective: 0.25, max_translation: 1.0, min_overlap: 0.3}
    - type: real                 # real footage, COLMAP tracks (about 1 sample in 14)
      weight: 0.3
      root: ${AFFINEFORMER_REAL:-~/.cache/affineformer/real}
      size: [320, 240]
      zoom: [1.0, 1.5]
      length: 10000
      photometric: true
      flow: false                # no L_flow from tracks (light stage 10's choice)
loss:
  lambda_epi: 0.1                # as the light stages: a tenth of L_f, on matches no track supervises
trainer:
  seed: 4
optim:
  lr: 1.5e-4
  warmup: 20
  milestones: [1500]
  milestone_unit: step
