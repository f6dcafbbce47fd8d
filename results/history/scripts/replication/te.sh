#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# Temporal ensembling on the replication seeds (400000+), paired with the
# rows of results/replication/<task>.json: does the test seeds' comparison
# with TE (results/te_runs.sh) hold on seeds nothing else uses? TE costs
# about 40-55 s an episode here, so it runs as two resumable shards into
# results/replication/te/, which results/replication/against_te.py reads
# (the replication file itself is left as it is). Run for insertion-human on
# its first 100 replication seeds: bash results/replication/te.sh sim_insertion_human 100 0/2 (and 1/2).
# Portable numerics, one thread.
# Usage: bash results/replication/te.sh TASK EPISODES SHARD   (SHARD 0/2 or 1/2)
set -euo pipefail
cd "$(dirname "$0")/../.."
H=${HOST_HARNESS:-target/release/host-harness}
task=${1:?task} episodes=${2:?episodes} shard=${3:?shard, 0/2 or 1/2}
mkdir -p results/replication/te
resume=()
[ -f "results/replication/te/$task.shard-${shard%/*}-of-${shard#*/}.json" ] && resume=(--resume)
"$H" --numerics portable --threads 1 eval --task "$task" --policies temporal_ensemble \
  --episodes "$episodes" --seed-start 400000 --shard "$shard" --out "results/replication/te/$task.json" "${resume[@]}"
