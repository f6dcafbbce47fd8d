#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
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
