#!/usr/bin/env bash
# One prepared GPU session: train the config's model variant (light or full) for at most MINUTES
# minutes, continuing from the shipped weights of that variant when they exist, then export the
# weights and the log into OUT.
#   scripts/gpu_train.sh OUT [MINUTES] [CONFIG]
# CONFIG defaults to configs/synthetic-light-gpu.yaml; configs/synthetic-full-gpu.yaml trains `full`.
# Writes OUT/affineformer-VARIANT.safetensors, OUT/train.log, OUT/metrics.csv, OUT/throughput.txt.
# Test it on the CPU first: scripts/gpu_train.sh /tmp/gpu-test 0.3 configs/synthetic-full-gpu.yaml
# Before shipping the export, give it its inference defaults (on the CPU machine, which has the photos):
#   python scripts/calibrate_inference.py --weights OUT/affineformer-VARIANT.safetensors --pose-pairs 48 \
#     --iterations 1,2,3,4 --prewarp none,similarity,affine,homography --write
set -euo pipefail
OUT=${1:?usage: gpu_train.sh OUT [MINUTES] [CONFIG]}
MINUTES=${2:-9}
CONFIG=${3:-configs/synthetic-light-gpu.yaml}
mkdir -p "$OUT"
RUN=$(mktemp -d)
VARIANT=$(python -c "import sys; from affineformer.training.config import load_config
print(load_config(sys.argv[1]).model.variant)" "$CONFIG")
INIT=src/affineformer/weights/affineformer-$VARIANT.safetensors
INIT_ARGS=()
[ -f "$INIT" ] && INIT_ARGS=(--init-weights "$INIT")
echo "variant $VARIANT, init: ${INIT_ARGS[*]:-random}"
start=$(date +%s)
affineformer train --config "$CONFIG" --output "$RUN" --max-minutes "$MINUTES" "${INIT_ARGS[@]}" \
  --export-weights "$OUT/affineformer-$VARIANT.safetensors" > "$OUT/train.log" 2>&1
end=$(date +%s)
cp "$(find "$RUN" -name 'metrics*.csv' | head -n 1)" "$OUT/metrics.csv"
python - "$OUT" "$((end - start))" "$CONFIG" <<'PY'
import csv, sys
out, secs, cfg = sys.argv[1], int(sys.argv[2]), sys.argv[3]
rows = list(csv.DictReader(open(f"{out}/metrics.csv")))
steps = 1 + max(int(float(r["step"])) for r in rows if r.get("step"))
import torch
dev = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu"
line = f"{cfg}: {steps} steps in {secs} s ({secs / max(steps, 1):.2f} s/step, wall incl. start-up) on {dev}\n"
open(f"{out}/throughput.txt", "w").write(line)
print(line, end="")
PY
