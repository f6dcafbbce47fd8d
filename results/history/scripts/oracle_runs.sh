#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# The headroom of issue 28, part 2: the rollout oracle (oracle_k<N>_te,
# evaluation only) beside the fixed_k<N>_te frontier and the shipped
# selectors on 50 validation seeds
# (200000+), portable numerics, one thread, into
# results/<task>/oracle_validation.json. Resumable: rerun it after a kill.
# Usage: bash results/oracle_runs.sh [TASK ...]
set -euo pipefail
cd "$(dirname "$0")/.."
H=${HOST_HARNESS:-target/release/host-harness}
tasks=("$@")
[ ${#tasks[@]} -gt 0 ] || tasks=(sim_transfer_cube_human sim_insertion_scripted)
rules=fixed_k100_te,fixed_k70_te,fixed_k50_te,fixed_k40_te,fixed_k30_te,fixed_k20_te,fixed_k10_te
for task in "${tasks[@]}"; do
  # The shipped selectors on the same seeds: the share of the headroom they capture.
  selectors="adaptive_f32=weights/selector/$task.f32.ksel"
  [ -f "weights/selector/$task.te.f32.ksel" ] && selectors="$selectors,adaptive_te=weights/selector/$task.te.f32.ksel"
  for policies in "$rules" oracle_k50_te oracle_k20_te "$selectors"; do
    out="results/$task/oracle_validation.json"
    resume=()
    [ -f "$out" ] && resume=(--resume)
    "$H" --numerics portable --threads 1 eval --task "$task" --policies "$policies" \
      --episodes 50 --seed-start 200000 --out "$out" "${resume[@]}"
  done
done
