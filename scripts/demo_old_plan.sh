#!/usr/bin/env bash
# The demo's plan as it stood when issue 18 was filed (2026-12-13, 579 s then): a frozen
# Lite0 with its head trained 200 epochs at lr 1e-3, γ 0.98, one uniform and one hierarchical
# refinement of every 3rd test query (Levenberg–Marquardt, 4-px blur over 10 steps, stop after
# 5 still steps), run stage by stage with today's commands and timed.
#
#   scripts/demo_old_plan.sh OUT [HRAPR]   (HRAPR: the binary, default target/release/hrapr)
#
# The room is the demo's (1000 train / 300 test frames at 320×240, seed 0). Each stage's wall
# time goes to OUT/times.txt and stdout.
set -euo pipefail
out=${1:?usage: scripts/demo_old_plan.sh OUT [HRAPR]}
h=${2:-target/release/hrapr}
mkdir -p "$out"
: > "$out/times.txt"
stage() {
  local name=$1; shift
  local t0; t0=$(date +%s.%N)
  "$@"
  local t1; t1=$(date +%s.%N)
  printf '%-10s %7.1f s\n' "$name" "$(echo "$t1 - $t0" | bc)" | tee -a "$out/times.txt"
}
stage synth "$h" synth --scene room --out "$out/room" --train-frames 1000 --test-frames 300 \
  --size 320x240 --seed 0 --layout 7scenes
stage train "$h" train --dataset "$out/room" --out "$out/model" --epochs 200 --lr 1e-3 \
  --batch-size 64 --aug-copies 0 --resize 256 --crop 224 --seed 0
stage predict "$h" predict --model "$out/model" --dataset "$out/room" --split test \
  --out "$out/predictions.txt" --embeddings "$out/test_features.npy"
stage db "$h" db build --model "$out/model" --dataset "$out/room" --out "$out/db.safetensors"
stage score "$h" score --db "$out/db.safetensors" --predictions "$out/predictions.txt" \
  --features "$out/test_features.npy" --dth 0.2 --out "$out/similarity.txt"
stage field "$h" field train --dataset "$out/room" --model "$out/model" --out "$out/field" \
  --steps 600 --rays 1024 --grid 30x40 --samples 48 --seed 0
common=(--field "$out/field" --dataset "$out/room" --split test --predictions "$out/predictions.txt"
  --steps 5,10,20,30,40,50 --verify --lr-rotation 0.02 --lr-translation 0.05 --blur-sigma 4
  --blur-steps 10 --optimizer lm --stop-patience 5 --every 3)
stage uniform "$h" refine "${common[@]}" --out-dir "$out/refine"
stage hier "$h" refine "${common[@]}" --out-dir "$out/refine" --similarity "$out/similarity.txt" \
  --gamma 0.98 --hs-steps 10 --ls-steps 50
awk '{s += $2} END {printf "total      %7.1f s\n", s}' "$out/times.txt" | tee -a "$out/times.txt"
