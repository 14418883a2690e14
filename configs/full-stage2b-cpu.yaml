# Stage 2b of the paper's main model on this project's 2-core CPU (issue 18): stage 2's data and rate
# (configs/full-stage2-cpu.yaml), again from stage 1's export, with L_cs measured in normalised grid
# units instead of 1/8-grid cells. In cells, L_cs (tens of cells^2) outweighs L_ce (about 3) and,
# under gradient clipping, held the full model's focal loss at 2.70 for 1800 steps (stage 1 and the
# first 649 steps of stage 2); on one fixed batch from stage 1's export, 40 steps at lr 3e-4 lowered
# L_ce 3.40 -> 3.25 with L_cs in cells, 3.40 -> 1.54 without L_cs and 3.40 -> 2.39 (20 steps) in
# normalised units (docs/design.md "Full weights on the CPU").
#   affineformer train --config configs/full-stage2b-cpu.yaml --output runs/full-stage2b \
#     --init-weights runs/full-stage1.safetensors --precision bf16-mixed --max-minutes 75 \
#     --export-weights runs/full-stage2b.safetensors
base: full-stage2-cpu.yaml
loss:
  cs_units: normalized           # the paper's lambda1 = 1 on positions / max(H8, W8) (READING_NOTES 11)
