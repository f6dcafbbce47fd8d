#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# Temporal ensembling (ACT queried every step, m = 0.01) on the 200 test
# seeds (100000+), paired with the rows of results/<task>/eval.json: same
# numerics (portable, one thread), same seeds. TE costs about 40-55 s an
# episode here, so each task runs as two shards into results/te/, which a
# killed run resumes; when both shards of a task hold 200 episodes between
# them, merge them into the task's table:
#   host-harness merge results/te/<task>.shard-0-of-2.json results/te/<task>.shard-1-of-2.json --out results/<task>/eval.json
# Usage: bash results/te_runs.sh TASK [SHARD ...]   (default shards: 0/2 1/2)
set -euo pipefail
cd "$(dirname "$0")/.."
H=${HOST_HARNESS:-target/release/host-harness}
task=$1; shift
shards=("$@")
[ ${#shards[@]} -gt 0 ] || shards=(0/2 1/2)
for shard in "${shards[@]}"; do
  out="results/te/$task.json"   # eval writes the shard beside it: $task.shard-I-of-N.json
  resume=()
  [ -f "results/te/$task.shard-${shard%/*}-of-${shard#*/}.json" ] && resume=(--resume)
  "$H" --numerics portable --threads 1 eval --task "$task" --policies temporal_ensemble \
    --episodes 200 --seed-start 100000 --shard "$shard" --out "$out" "${resume[@]}"
done
