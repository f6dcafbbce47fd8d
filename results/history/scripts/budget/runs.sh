#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# Issue 28, part 3: the two PPO levers not tried before, a query budget
# (dual ascent on the query cost, train-selector --query-budget) with the
# short-k' candidate set, and the plain selector retrained with the corrected
# PPO. The candidates and the rule were fixed before any of these rows ran:
#
#   sim_insertion_human (the one task below TE), ensembled execution, 60 PPO iterations (cpu preset):
#     adaptive_te_budget10   candidates 10,20,30,50,70,100, budget 10 queries per episode
#     adaptive_te_budget20   candidates 10,20,30,50,70,100, budget 20
#     adaptive_te_short20    candidates 5,10,20,30,50, budget 20 (short k' smoothed by TE)
#   sim_transfer_cube_human, plain execution:
#     adaptive_f32_ppofix    the shipped adaptive_f32's command, on the corrected PPO (dropout/eps fix)
#
# Validation: seeds 200000-200199. Insertion-human adds these rows and the
# rules fixed_k10_te and fixed_k20_te to its 200-seed files (results/distill/
# sim_insertion_human_val200*.json); transfer-human gets a 200-seed file of
# its own: adaptive_f32 (shipped), the retrained one, and fixed_k{20,30,40,50,70,100}_te.
# The rule is results/stale/select.py (the largest paired margin over the
# matched rule) over a task's 200-seed files. A new policy that is chosen runs
# once on the test seeds (and on the MCU, 20 test seeds); one that is not
# keeps its validation row only.
#
# Portable numerics, one thread; every step resumable.
#   bash results/budget/runs.sh train NAME     a run into target/budget/NAME and its f32 image
#   bash results/budget/runs.sh val NAME       NAME on the validation seeds
#   bash results/budget/runs.sh rules TASK     the rules on the validation seeds
#   bash results/budget/runs.sh test NAME      a chosen NAME, once, on the test seeds
set -euo pipefail
cd "$(dirname "$0")/../.."
H=${HOST_HARNESS:-target/release/host-harness}
run=(--numerics portable --threads 1)
val=(--episodes 200 --seed-start 200000 --resume)

# NAME -> its task and train-selector flags.
spec() {
  case $1 in
    adaptive_te_budget10) echo "sim_insertion_human --execution ensembled --candidates 10,20,30,50,70,100 --query-budget 10" ;;
    adaptive_te_budget20) echo "sim_insertion_human --execution ensembled --candidates 10,20,30,50,70,100 --query-budget 20" ;;
    adaptive_te_short20) echo "sim_insertion_human --execution ensembled --candidates 5,10,20,30,50 --query-budget 20" ;;
    adaptive_f32_ppofix) echo "sim_transfer_cube_human" ;;
    *) echo "unknown run $1" >&2; exit 2 ;;
  esac
}
image() { echo "target/budget/$1.f32.ksel"; }
val_file() { echo "results/budget/${1}_val200.json"; }

case ${1:?usage: runs.sh train NAME | val NAME | rules TASK | test NAME} in
  train)
    name=${2:?run name}
    read -r task flags <<< "$(spec "$name")"
    dir=target/budget/$name
    resume=(); [ -f "$dir/selector.json" ] && resume=(--resume)
    # shellcheck disable=SC2086  # flags are words
    "$H" "${run[@]}" train-selector --task "$task" --out "$dir" --preset cpu --reward semi-markov $flags "${resume[@]}"
    mkdir -p results/budget
    cp "$dir/selector.json" "results/budget/$name.selector.json"
    [ -f "$(image "$name")" ] || "$H" export --selector "$dir" --format f32 --out "$(image "$name")" ;;
  val)
    name=${2:?run name}
    read -r task _ <<< "$(spec "$name")"
    pols="$name=$(image "$name")"
    [ "$task" = sim_transfer_cube_human ] && pols+=",adaptive_f32=weights/selector/$task.f32.ksel"
    "$H" "${run[@]}" eval --task "$task" --policies "$pols" "${val[@]}" --out "$(val_file "$task")" ;;
  rules)
    task=${2:?task}
    case $task in
      sim_insertion_human)
        "$H" "${run[@]}" eval --task "$task" --policies fixed_k10_te,fixed_k20_te "${val[@]}" \
          --out results/budget/sim_insertion_human_val200_rules.json ;;
      sim_transfer_cube_human)
        "$H" "${run[@]}" eval --task "$task" \
          --policies fixed_k20_te,fixed_k30_te,fixed_k40_te,fixed_k50_te,fixed_k70_te,fixed_k100_te \
          "${val[@]}" --out "$(val_file "$task")" ;;
      *) echo "no rules planned for $task" >&2; exit 2 ;;
    esac ;;
  test)
    name=${2:?run name}
    read -r task _ <<< "$(spec "$name")"
    "$H" "${run[@]}" eval --task "$task" --policies "$name=$(image "$name")" \
      --episodes 200 --seed-start 100000 --out "results/$task/eval.json" --resume ;;
  *) echo "mode must be train, val, rules or test, not $1" >&2; exit 2 ;;
esac
