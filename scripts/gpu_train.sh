#!/usr/bin/env bash
# One prepared GPU session (issue: default weights): continue training the light model from the
# shipped weights for at most MINUTES minutes, then export the weights and the log into OUT.
#   scripts/gpu_train.sh OUT [MINUTES] [CONFIG]
# Writes OUT/affineformer-light.safetensors, OUT/train.log, OUT/metrics.csv, OUT/throughput.txt.
# Test it on the CPU first: scripts/gpu_train.sh /tmp/gpu-test 0.5 configs/synthetic-light.yaml
# Before shipping the export, give it its inference defaults (on the CPU machine, which has the photos):
#   python scripts/calibrate_inference.py --weights OUT/affineformer-light.safetensors --pose-pairs 48 \
#     --iterations 1,2,3,4 --prewarp none,similarity,affine,homography --write
set -euo pipefail
OUT=${1:?usage: gpu_train.sh OUT [MINUTES] [CONFIG]}
MINUTES=${2:-9}
CONFIG=${3:-configs/synthetic-light-gpu.yaml}
mkdir -p "$OUT"
RUN=$(mktemp -d)
INIT=src/affineformer/weights/affineformer-light.safetensors
INIT_ARGS=()
[ -f "$INIT" ] && INIT_ARGS=(--init-weights "$INIT")
start=$(date +%s)
affineformer train --config "$CONFIG" --output "$RUN" --max-minutes "$MINUTES" "${INIT_ARGS[@]}" \
  --export-weights "$OUT/affineformer-light.safetensors" > "$OUT/train.log" 2>&1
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
