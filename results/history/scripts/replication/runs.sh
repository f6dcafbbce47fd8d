#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# A replication of the chosen selectors' test results on 200 seeds that no
# choice, label or test run has used (400000-400199: labels live on 300000+
# below 300300, validation on 200000+, test on 100000+). Each selector runs
# beside its matched test rule and the rules next to it; nothing here feeds a
# choice. Portable numerics, one thread, resumable.
#   bash results/replication/runs.sh sim_insertion_scripted | sim_insertion_human | sim_transfer_cube_human
set -euo pipefail
cd "$(dirname "$0")/../.."
H=${HOST_HARNESS:-target/release/host-harness}
task=${1:?task}
case $task in
  sim_insertion_scripted)
    pols="adaptive_te_distill=weights/selector/$task.distill.f32.ksel,fixed_k70_te,fixed_k50_te" ;;
  sim_transfer_cube_human)
    pols="adaptive_f32=weights/selector/$task.f32.ksel,fixed_k70_te,fixed_k50_te" ;;
  sim_insertion_human)
    pols="adaptive_te_distill300=weights/selector/$task.distill300.f32.ksel,fixed_k70_te,fixed_k50_te,stale_cut_0.2_k50_te" ;;
  *) echo "no replication set for $task" >&2; exit 2 ;;
esac
out=results/replication/$task.json
resume=(); [ -f "$out" ] && resume=(--resume)
"$H" --numerics portable --threads 1 eval --task "$task" --policies "$pols" --episodes 200 --seed-start 400000 \
  --out "$out" "${resume[@]}"
