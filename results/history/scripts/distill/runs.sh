#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# A selector distilled from the rollout oracle's branch outcomes (issue 28,
# part 3: "a signal with less variance than 16-episode PPO batches").
# Portable numerics, one thread; every step resumable or idempotent.
#   bash results/distill/runs.sh labels TASK [EPISODES]   oracle_k50_te labels on seeds 300000+ (not
#                                                        test, not validation) into target/distill/
#   bash results/distill/runs.sh train TASK BIAS...      one distilled run and f32 image per length bias
#   bash results/distill/runs.sh validate TASK BIAS...   50 validation seeds (200000+) per image, into
#                                                        results/distill/<task>_val.json
#   bash results/distill/runs.sh test TASK BIAS          200 test seeds (100000+), once, into
#                                                        results/<task>/eval.json, as adaptive_distill
# The bias is chosen on the validation file alone by
# `python3 results/stale/select.py results/distill/<task>_val.json results/<task>/oracle_validation.json`.
set -euo pipefail
cd "$(dirname "$0")/../.."
H=${HOST_HARNESS:-target/release/host-harness}
run=(--numerics portable --threads 1)
mode=${1:?usage: runs.sh labels TASK [EPISODES] | train TASK BIAS... | validate TASK BIAS... | test TASK BIAS}
task=${2:?task}
shift 2
labels=target/distill/$task.labels.json
image() { echo "target/distill/${task}_b$1.f32.ksel"; }
case $mode in
  labels)
    resume=(); [ -f "$labels" ] && resume=(--resume)
    "$H" "${run[@]}" oracle-labels --task "$task" --base 50 --episodes "${1:-200}" --seed-start 300000 \
      --out "$labels" "${resume[@]}" ;;
  train)
    for bias in "$@"; do
      dir=target/distill/${task}_b$bias
      [ -d "$dir" ] || "$H" "${run[@]}" distill-selector --task "$task" --labels "$labels" --out "$dir" \
        --length-bias "$bias"
      [ -f "$(image "$bias")" ] || "$H" export --selector "$dir" --format f32 --out "$(image "$bias")"
    done ;;
  validate)
    pols=""
    for bias in "$@"; do pols+="${pols:+,}adaptive_te_distill_b$bias=$(image "$bias")"; done
    out=results/distill/${task}_val.json
    resume=(); [ -f "$out" ] && resume=(--resume)
    "$H" "${run[@]}" eval --task "$task" --policies "$pols" --episodes 50 --seed-start 200000 \
      --out "$out" "${resume[@]}" ;;
  test)
    bias=${1:?bias}
    "$H" "${run[@]}" eval --task "$task" --policies "adaptive_te_distill=$(image "$bias")" \
      --episodes 200 --seed-start 100000 --out "results/$task/eval.json" --resume ;;
  *) echo "mode must be labels, train, validate or test, not $mode" >&2; exit 2 ;;
esac
