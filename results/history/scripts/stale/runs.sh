#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# The stale-plan trigger (issue 28, decisions inside a chunk): the commands
# behind results/stale/. Portable numerics, one thread. Resumable.
#   bash results/stale/runs.sh validate TASK...   50 validation seeds (200000+)
#   bash results/stale/runs.sh test TASK POLICY    200 test seeds (100000+), once,
#                                                  into results/<task>/eval.json
# The trigger for each task is chosen on the validation file alone by
# `python3 results/stale/select.py results/stale/<task>_val.json [rules.json]`
# (largest paired margin over the matched validation rule, ties to fewer queries).
set -euo pipefail
cd "$(dirname "$0")/../.."
H=${HOST_HARNESS:-target/release/host-harness}
mode=${1:?usage: runs.sh validate TASK... | test TASK POLICY}
shift
case $mode in
  validate)
    for task in "$@"; do
      pols=()
      case $task in
        # Tasks whose validation rules are in results/<task>/oracle_validation.json: the full grid.
        sim_insertion_scripted|sim_transfer_cube_human)
          for k in 100 70 50; do for x in 0.1 0.2 0.4 0.8; do pols+=("stale_cut_${x}_k${k}_te"); done; done ;;
        # The others: their validation rules and the grid's best region.
        *)
          pols=(fixed_k100_te fixed_k70_te fixed_k50_te fixed_k40_te fixed_k30_te fixed_k20_te
                stale_cut_0.2_k70_te stale_cut_0.1_k70_te stale_cut_0.2_k50_te stale_cut_0.1_k50_te) ;;
      esac
      out=results/stale/${task}_val.json
      resume=(); [ -f "$out" ] && resume=(--resume)
      "$H" --numerics portable --threads 1 eval --task "$task" --policies "$(IFS=,; echo "${pols[*]}")" \
        --episodes 50 --seed-start 200000 --out "$out" "${resume[@]}"
    done ;;
  test)
    task=${1:?task}; policy=${2:?policy}
    "$H" --numerics portable --threads 1 eval --task "$task" --policies "$policy" \
      --episodes 200 --seed-start 100000 --out "results/$task/eval.json" --resume ;;
  *) echo "mode must be validate or test, not $mode" >&2; exit 2 ;;
esac
