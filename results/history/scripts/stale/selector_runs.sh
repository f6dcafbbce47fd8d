#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# The shipped selectors with the stale-plan trigger (issue 28, part 3: the
# selector picks k', the trigger may end the chunk earlier), policy names
# adaptive_te_stale_<x>. Portable numerics, one thread. Resumable.
#   bash results/stale/selector_runs.sh validate TASK...  50 validation seeds (200000+),
#                                                         x in {0.1, 0.2}
#   bash results/stale/selector_runs.sh test TASK POLICY  200 test seeds (100000+), once,
#                                                         into results/<task>/eval.json
# The threshold is chosen on the validation file alone by
# `python3 results/stale/select.py results/stale/<task>_selector_val.json RULES.json`.
set -euo pipefail
cd "$(dirname "$0")/../.."
H=${HOST_HARNESS:-target/release/host-harness}
mode=${1:?usage: selector_runs.sh validate TASK... | test TASK POLICY}
shift
case $mode in
  validate)
    for task in "$@"; do
      image=weights/selector/$task.te.f32.ksel
      pols="adaptive_te=$image,adaptive_te_stale_0.1=$image,adaptive_te_stale_0.2=$image"
      out=results/stale/${task}_selector_val.json
      resume=(); [ -f "$out" ] && resume=(--resume)
      "$H" --numerics portable --threads 1 eval --task "$task" --policies "$pols" \
        --episodes 50 --seed-start 200000 --out "$out" "${resume[@]}"
    done ;;
  test)
    task=${1:?task}; policy=${2:?policy}
    "$H" --numerics portable --threads 1 eval --task "$task" --policies "$policy=weights/selector/$task.te.f32.ksel" \
      --episodes 200 --seed-start 100000 --out "results/$task/eval.json" --resume ;;
  *) echo "mode must be validate or test, not $mode" >&2; exit 2 ;;
esac
