#!/usr/bin/env bash
# Rerun the README's two-view tables with one weights file, every method in one run per benchmark,
# each table's log in OUT/<name>.txt (stdout and stderr, with its wall time). For a change of the
# shipped file's inference defaults (docs/design.md "Real footage in training", round 15): write the
# new defaults into a copy, run this on the copy, update README and docs/weights.md from the logs,
# then copy the file into the package.
#
#   scripts/rerun_readme_tables.sh WEIGHTS OUT      # about 60 minutes on this project's 2-core CPU (2026-12-24)
#   DRY=1 scripts/rerun_readme_tables.sh WEIGHTS OUT  # print the commands only
#   ALSO=affineformer-light scripts/rerun_readme_tables.sh WEIGHTS OUT  # more AffineFormer methods in
#       every `eval` table beside WEIGHTS (here the shipped light file, for both variants in one run);
#       the benchmarks/ scripts run WEIGHTS only
#   ONLY=real-test,plaza48 scripts/rerun_readme_tables.sh WEIGHTS OUT  # only the tables named (in the
#       script's order), for a session too short for all of them; the others can follow later
#
# Resumes: a table whose log in OUT ends with its wall-time line is finished and is not run again
# (delete its log to rerun it). An interrupted table starts over.
#
# Needs the real benchmark (scripts/build_real_benchmark.py), the photos
# (scripts/fetch_training_photos.py) and the learned baselines (README "Evaluation").
# The SfM tables are not here: `reconstruct` matches with no confidence floor and applies its own.
set -euo pipefail
if [ $# -ne 2 ]; then
  echo "usage: $0 WEIGHTS OUT" >&2
  exit 2
fi
WEIGHTS=$1
OUT=$2
if [ -z "${DRY:-}" ] && [ ! -f "$WEIGHTS" ]; then
  echo "error: weights file not found: $WEIGHTS" >&2
  exit 2
fi
AF=affineformer${ALSO:+,$ALSO}
ALL=$AF,sift,orb,xfeat,disk+lightglue,aliked+lightglue
HELDOUT=~/.cache/affineformer/photos/heldout.txt
VALCACHE=~/.cache/affineformer/validation
mkdir -p "$OUT"

run() {  # run NAME COMMAND...: one table, logged
  local name=$1
  shift
  if [ -n "${ONLY:-}" ] && [[ ",$ONLY," != *",$name,"* ]]; then
    return
  fi
  if [ -f "$OUT/$name.txt" ] && tail -n 1 "$OUT/$name.txt" | grep -Eq "^== $name: [0-9]+ s"; then
    echo "$name: done ($OUT/$name.txt)"
    return
  fi
  if [ -n "${DRY:-}" ]; then
    echo "$name: $*"
    return
  fi
  echo "== $name: $*" | tee "$OUT/$name.txt"
  local t0=$SECONDS
  "$@" >>"$OUT/$name.txt" 2>&1
  echo "== $name: $((SECONDS - t0)) s ($(date -u +%H:%M) UTC)" | tee -a "$OUT/$name.txt"
}

W=(--weights "$WEIGHTS")
Q=(--quiet)  # no progress bar in the logs
run pose16 affineformer eval pose "${Q[@]}" --benchmark synthetic --methods "$ALL" --max-pairs 16 "${W[@]}" \
  --output "$OUT/pose16"
run pose16-none affineformer eval pose "${Q[@]}" --benchmark synthetic --methods "$AF" --prewarp none \
  --max-pairs 16 "${W[@]}"
run hom16 affineformer eval homography "${Q[@]}" --benchmark synthetic --methods "$ALL" --max-pairs 16 "${W[@]}" \
  --output "$OUT/hom16"
run hom16-none affineformer eval homography "${Q[@]}" --benchmark synthetic --methods "$AF" --prewarp none \
  --max-pairs 16 "${W[@]}"
run held16 affineformer eval homography "${Q[@]}" --benchmark synthetic --data-root "$HELDOUT" --methods "$ALL" \
  --max-pairs 16 "${W[@]}" --output "$OUT/held16"
run held16-none affineformer eval homography "${Q[@]}" --benchmark synthetic --data-root "$HELDOUT" \
  --methods "$AF" --prewarp none --max-pairs 16 "${W[@]}"
run real-test affineformer eval pose "${Q[@]}" --benchmark real --split test --methods "$ALL" "${W[@]}" \
  --output "$OUT/real-test"
run real-val affineformer eval pose "${Q[@]}" --benchmark real --split val --methods "$ALL" "${W[@]}" \
  --output "$OUT/real-val"
run epipolar-px-test python benchmarks/real_epipolar_px.py --split test \
  --methods affineformer,sift,disk+lightglue,aliked+lightglue "${W[@]}"
run epipolar-px-val python benchmarks/real_epipolar_px.py --split val \
  --methods affineformer,sift,disk+lightglue,aliked+lightglue "${W[@]}"
run prewarp-vs-none python benchmarks/prewarp_vs_none.py --max-pairs 24 "${W[@]}" \
  --output "$OUT/prewarp-vs-none.json"
run plaza48 affineformer eval pose "${Q[@]}" --benchmark synthetic-plaza --methods "$ALL" --max-pairs 48 \
  --cache-dir "$VALCACHE" "${W[@]}" --output "$OUT/plaza48"
run plaza48-none affineformer eval pose "${Q[@]}" --benchmark synthetic-plaza --methods "$AF" --prewarp none \
  --max-pairs 48 --cache-dir "$VALCACHE" "${W[@]}"
run zoom24 affineformer eval homography "${Q[@]}" --benchmark synthetic-zoom --methods "$ALL" --max-pairs 24 "${W[@]}" \
  --output "$OUT/zoom24"
run zoom24-search affineformer eval homography "${Q[@]}" --benchmark synthetic-zoom --methods "$AF" \
  --scale search --max-pairs 24 "${W[@]}"
run rot24 affineformer eval homography "${Q[@]}" --benchmark synthetic-rotated --methods "$ALL" --max-pairs 24 \
  "${W[@]}" --output "$OUT/rot24"
run rot24-search affineformer eval homography "${Q[@]}" --benchmark synthetic-rotated --methods "$AF" \
  --rotation search --max-pairs 24 "${W[@]}"
