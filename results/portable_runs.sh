#!/usr/bin/env bash
# The rows of results/<task>/eval.json, all under one numerics fingerprint
# (portable mode, one thread): vanilla ACT, the shipped selectors and
# fixed_k10_te on the 200 test seeds (100000+). Resumable: rerun it after a
# kill and each policy continues from its saved episodes.
# Usage: bash results/portable_runs.sh [TASK ...]
set -euo pipefail
cd "$(dirname "$0")/.."
H=target/release/host-harness
tasks=("$@")
[ ${#tasks[@]} -gt 0 ] || tasks=(sim_transfer_cube_human sim_insertion_scripted sim_insertion_human sim_transfer_cube_scripted)
for task in "${tasks[@]}"; do
  policies="fixed_k100,adaptive_f32=weights/selector/$task.f32.ksel"
  [ -f "weights/selector/$task.te.f32.ksel" ] && policies="$policies,adaptive_te=weights/selector/$task.te.f32.ksel"
  policies="$policies,fixed_k10_te"
  out="results/$task/eval.json"
  resume=()
  [ -f "$out" ] && resume=(--resume)
  "$H" --numerics portable --threads 1 eval --task "$task" --policies "$policies" \
    --episodes 200 --seed-start 100000 --out "$out" "${resume[@]}"
done
