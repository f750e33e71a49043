#!/usr/bin/env bash
# The main job: train the paper's modified MADDPG on the bundled case-study
# line, then evaluate the trained policy against every dispatching rule on
# 200 shifts with seeds the training never used (paired: every policy meets
# the same failures and orders).
#
#   bash scripts/case-study.sh [OUT_DIR]      (default runs/paper-case-study)
#
# Re-running resumes an interrupted training run from its checkpoint.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/paper-case-study}
line=examples/lines/paper-case-study.yaml
bin=target/release/fmsched

cargo build --release --locked
"$bin" check "$line"
resume=()
[ -f "$out/checkpoint.safetensors" ] && resume=(--resume)
"$bin" train "$line" --algo modified-maddpg --episodes 150 --seed 0 --out "$out" "${resume[@]}"
"$bin" compare "$line" --policies "$out/policy.safetensors,rules" --episodes 200 --seed 1000000
echo "policy: $out/policy.safetensors  (training curve: $out/curve.csv, $out/curve.png)"
