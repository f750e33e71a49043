#!/usr/bin/env bash
# Session 3's check that learning beats the best rule beyond the case study:
# train modified MADDPG with the defaults on three lines of
# `fmsched gen-lines --count 3 --seed 2027` (seed chosen before any result
# was seen; copies in examples/lines/coordination/) and on the hand-written
# examples/lines/five-machine-three-robot.yaml, then compare each policy with
# every rule and the planner on 200 unseen shifts (seeds 1,000,000..).
#
#   bash scripts/coordination-study.sh [OUT_DIR]   (default runs/coordination)
#
# Re-running resumes interrupted trainings. docs/results.md has the figures.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/coordination}
bin=target/release/fmsched
mkdir -p "$out"
cargo build --release --locked
for line in examples/lines/coordination/line-000.yaml examples/lines/coordination/line-001.yaml \
            examples/lines/coordination/line-002.yaml examples/lines/five-machine-three-robot.yaml; do
  name=$(basename "$line" .yaml)
  dir="$out/$name"
  resume=()
  [ -f "$dir/checkpoint.safetensors" ] && resume=(--resume)
  /usr/bin/time -f "$name: training took %e s" \
    "$bin" train "$line" --algo modified-maddpg --episodes 150 --seed 0 --out "$dir" --no-progress "${resume[@]}" \
    > "$dir.train.log" 2>&1 || { cat "$dir.train.log"; exit 1; }
  tail -n 1 "$dir.train.log"
  "$bin" compare "$line" --policies "$dir/policy.safetensors,rules,rollout" --episodes 200 \
    --seed 1000000 --no-progress | tee "$dir.compare.txt"
done
