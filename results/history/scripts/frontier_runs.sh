#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# The fixed-schedule frontier (issue 28, part 1) on the 200 test seeds
# (100000+), portable numerics, one thread, into results/<task>/eval.json
# beside the adaptive rows so that every comparison is paired:
#   fixed_k<N>_te  ensembled execution, a new ACT query every N steps
#   fixed_k<N>     the first N actions of every chunk, as predicted
# for N in 5 10 20 30 40 50 70 100. Resumable: rerun it after a kill and
# each policy continues from its saved episodes.
# Usage: bash results/frontier_runs.sh FAMILY TASK...   (FAMILY: te | plain)
set -euo pipefail
cd "$(dirname "$0")/.."
H=${HOST_HARNESS:-target/release/host-harness}
family=${1:?usage: frontier_runs.sh te|plain TASK...}
shift
tasks=("$@")
[ ${#tasks[@]} -gt 0 ] || tasks=(sim_transfer_cube_human sim_insertion_scripted sim_insertion_human sim_transfer_cube_scripted)
# Cheapest first, so that the budgets the selectors run at are there first.
ns=(100 70 50 40 30 20 10 5)
for task in "${tasks[@]}"; do
  policies=()
  for n in "${ns[@]}"; do
    case $family in
      te) policies+=("fixed_k${n}_te") ;;
      plain) policies+=("fixed_k${n}") ;;
      *) echo "family must be te or plain, not $family" >&2; exit 2 ;;
    esac
  done
  list=$(IFS=,; echo "${policies[*]}")
  out="results/$task/eval.json"
  resume=()
  [ -f "$out" ] && resume=(--resume)
  "$H" --numerics portable --threads 1 eval --task "$task" --policies "$list" \
    --episodes 200 --seed-start 100000 --out "$out" "${resume[@]}"
done
