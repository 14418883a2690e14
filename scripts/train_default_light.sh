#!/usr/bin/env bash
# Reproduce the shipped AffineFormer-L weights from scratch on a CPU (docs/weights.md):
#   scripts/train_default_light.sh OUT
# Stage 1: configs/synthetic-light.yaml from random initialisation, 1960 steps (256x256, batch 2).
# Stage 2: configs/synthetic-light-stage2.yaml from the stage-1 weights (fresh optimizer): the full
#          rotation/scale range of the benchmarks, more photo homographies; 1160 steps.
# Stage 3: configs/synthetic-light-stage3.yaml from the stage-2 weights (fresh optimizer): 384x384,
#          batch 1, large translations between the views; STAGE3_STEPS steps.
# Stage 5: configs/synthetic-light-stage5.yaml from the stage-3 weights (fresh optimizer): the same
#          data with new scene seeds, exporting the moving average of the weights; STAGE5_STEPS steps.
# Stage 7: configs/synthetic-light-stage7.yaml from the stage-5 weights (fresh optimizer): new seeds,
#          two tail sources (strong zoom in / out), half the learning rate; STAGE7_STEPS steps.
#          (Stages 4, 6 and 8, configs/synthetic-light-stage{4,6,8}.yaml, were tried and not kept: docs/weights.md.)
# Then scripts/calibrate_inference.py picks the file's inference defaults on validation pairs and
# writes them into its metadata: the coarse threshold and refinement passes, then, at that cell, the
# prewarp mode (24 photo homographies and 48 rendered pose pairs, as for the shipped file; 10-15 min).
# About 6.5 hours on the project's 2-core CPU (1.4-2.1 s/step). Needs the training photos:
# python scripts/fetch_training_photos.py (once).
# Writes OUT/stage{1,2,3,5}.safetensors, OUT/affineformer-light.safetensors and each stage's log.
set -euo pipefail
OUT=${1:?usage: train_default_light.sh OUT}
STAGE1_STEPS=${STAGE1_STEPS:-1960}
STAGE2_STEPS=${STAGE2_STEPS:-1160}
STAGE3_STEPS=${STAGE3_STEPS:-3721}
STAGE5_STEPS=${STAGE5_STEPS:-2901}
STAGE7_STEPS=${STAGE7_STEPS:-4188}
export AFFINEFORMER_PHOTOS=${AFFINEFORMER_PHOTOS:-$HOME/.cache/affineformer/photos}
mkdir -p "$OUT"
affineformer train --config configs/synthetic-light.yaml --output "$OUT/stage1" \
  --max-steps "$STAGE1_STEPS" --export-weights "$OUT/stage1.safetensors" > "$OUT/stage1.log" 2>&1
affineformer train --config configs/synthetic-light-stage2.yaml --output "$OUT/stage2" \
  --init-weights "$OUT/stage1.safetensors" --max-steps "$STAGE2_STEPS" \
  --export-weights "$OUT/stage2.safetensors" > "$OUT/stage2.log" 2>&1
affineformer train --config configs/synthetic-light-stage3.yaml --output "$OUT/stage3" \
  --init-weights "$OUT/stage2.safetensors" --max-steps "$STAGE3_STEPS" \
  --export-weights "$OUT/stage3.safetensors" > "$OUT/stage3.log" 2>&1
affineformer train --config configs/synthetic-light-stage5.yaml --output "$OUT/stage5" \
  --init-weights "$OUT/stage3.safetensors" --max-steps "$STAGE5_STEPS" \
  --export-weights "$OUT/stage5.safetensors" > "$OUT/stage5.log" 2>&1
affineformer train --config configs/synthetic-light-stage7.yaml --output "$OUT/stage7" \
  --init-weights "$OUT/stage5.safetensors" --max-steps "$STAGE7_STEPS" \
  --export-weights "$OUT/affineformer-light.safetensors" > "$OUT/stage7.log" 2>&1
python scripts/calibrate_inference.py --weights "$OUT/affineformer-light.safetensors" --pose-pairs 48 \
  --iterations 1,2,3,4 --prewarp none,similarity,affine,homography --write > "$OUT/calibration.log" 2>&1
echo "wrote $OUT/affineformer-light.safetensors"
