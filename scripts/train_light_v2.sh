#!/usr/bin/env bash
# Reproduce the AffineFormer-L weights shipped on 2026-12-16 (v2, docs/weights.md) from the stage-7
# file shipped before them (scripts/train_default_light.sh, or git show f3dae7e:src/affineformer/weights/affineformer-light.safetensors):
#   scripts/train_light_v2.sh STAGE7.safetensors OUT
# Stage 11b: configs/light-stage11b-families.yaml (scene families, no real footage), 1651 steps.
# Stage 12:  configs/light-stage12-families-real.yaml (+ dlib's table video, 1 sample in 9), 4338 steps.
# Stage 13:  configs/light-stage13-families-real-hom.yaml (photo homographies x2), 3815 steps.
# Stage 15:  configs/light-stage15-families-real-hom2.yaml (plain photo homographies x2 again), 3562 steps.
# Each stage starts from the previous stage's exported moving average with a fresh optimiser, bf16.
# Then 0.5 x stage 13 + 0.5 x stage 15 (affineformer.weights.interpolate_weights, docs/design.md
# "Real footage in training", round 11), the stage-7 file's inference defaults, and
# scripts/calibrate_confidence.py (threshold on the real validation scenes, confidence calibration).
# About 5 hours on one core of the project's CPU (0.7-0.8 step/s). Needs the training photos
# (python scripts/fetch_training_photos.py) and the real train scene
# (python scripts/build_real_benchmark.py --only dlib-bobot-table) once.
set -euo pipefail
INIT=${1:?usage: train_light_v2.sh STAGE7.safetensors OUT}
OUT=${2:?usage: train_light_v2.sh STAGE7.safetensors OUT}
export AFFINEFORMER_PHOTOS=${AFFINEFORMER_PHOTOS:-$HOME/.cache/affineformer/photos}
mkdir -p "$OUT"
prev=$INIT
for stage in "11b light-stage11b-families 1651" "12 light-stage12-families-real 4338" \
             "13 light-stage13-families-real-hom 3815" "15 light-stage15-families-real-hom2 3562"; do
  read -r name config steps <<< "$stage"
  affineformer train --config "configs/$config.yaml" --output "$OUT/stage$name" --init-weights "$prev" \
    --precision bf16-mixed --max-steps "$steps" --export-weights "$OUT/stage$name.safetensors" \
    > "$OUT/stage$name.log" 2>&1
  prev=$OUT/stage$name.safetensors
done
python - "$INIT" "$OUT" <<'EOF'
import sys
from affineformer.weights import interpolate_weights, read_inference_defaults, set_inference_defaults
init, out = sys.argv[1], sys.argv[2]
path = interpolate_weights(f"{out}/stage13.safetensors", f"{out}/stage15.safetensors", 0.5,
                           f"{out}/affineformer-light.safetensors")
set_inference_defaults(path, read_inference_defaults(init))
EOF
python scripts/calibrate_confidence.py --weights "$OUT/affineformer-light.safetensors" --write \
  > "$OUT/calibration.log" 2>&1
echo "wrote $OUT/affineformer-light.safetensors"
