#!/usr/bin/env bash
# Runs every fuzz target (or those named) for RUNS executions each (default 10^7), JOBS (default 2) at a time,
# from its kept corpus (corpus/TARGET, grown here) and its seeds (seeds/TARGET), and prints a
# line per target: executions, seconds, crashes (artifacts/TARGET/), corpus size.
#   cargo +nightly install cargo-fuzz   # once
#   python3 fuzz/seeds.py && fuzz/run.sh [TARGET ...]
# RUNS=1000000 fuzz/run.sh pose_file   # fewer executions
# MAX_TIME=600 fuzz/run.sh              # at most 600 s a target (slow readers: onnx)
set -euo pipefail
cd "$(dirname "$0")"
RUNS="${RUNS:-10000000}"
MAX_TIME="${MAX_TIME:-0}"
JOBS="${JOBS:-2}"
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  mapfile -t targets < <(cargo +nightly fuzz list)
fi
# tract (the `onnx` feature) is most of the build, about 15 minutes on a fresh machine: it is
# built only when the onnx target runs.
features=()
if [ $# -eq 0 ] || printf '%s\n' "${targets[@]}" | grep -qx onnx; then features=(--features onnx); fi
if [ $# -eq 0 ]; then
  cargo +nightly fuzz build --sanitizer none -O "${features[@]}"
else
  for t in "${targets[@]}"; do cargo +nightly fuzz build --sanitizer none -O "${features[@]}" "$t"; done
fi
mkdir -p logs
run_one() {
  local t=$1
  mkdir -p "corpus/$t" "artifacts/$t"
  local start=$SECONDS
  cargo +nightly fuzz run --sanitizer none -O $FEATURES "$t" "corpus/$t" "seeds/$t" -- \
    -runs="$RUNS" -max_total_time="$MAX_TIME" -rss_limit_mb=2048 -malloc_limit_mb=2048 -timeout=10 -max_len=65536 \
    -dict=separator.dict -print_final_stats=1 >"logs/$t.log" 2>&1 || true
  local execs crashes
  execs=$(grep -o 'stat::number_of_executed_units: [0-9]*' "logs/$t.log" | awk '{print $2}' | tail -1)
  crashes=$(find "artifacts/$t" -type f | wc -l)
  printf '%s\t%s\t%s\t%s\t%s\n' "$t" "${execs:-0}" "$((SECONDS - start))" "$crashes" "$(ls "corpus/$t" | wc -l)"
}
export -f run_one
FEATURES="${features[*]:-}"
export RUNS MAX_TIME FEATURES
printf 'target\texecutions\tseconds\tcrashes\tcorpus\n'
printf '%s\n' "${targets[@]}" | xargs -P "$JOBS" -I{} bash -c 'run_one {}'
