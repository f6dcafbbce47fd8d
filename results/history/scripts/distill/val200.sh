#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# Insertion-human, chosen again on 200 validation seeds (issue 28). On 50 seeds
# its candidates made 5 to 10 successes each, too few to tell them apart, and
# the policy chosen there (adaptive_te_distill, bias 0.5) then lost to TE on
# the test seeds (28 vs 33 of 200). The candidate set and the rule were fixed
# before any of these 200-seed rows ran:
#   stale_cut_0.2_k50_te                 the trigger (its test row exists: 38/200)
#   adaptive_te_distill_b0.5             the shipped distilled image (test row: 28/200)
#   adaptive_te_distill300_b0.5, _b1     distilled from 300 label episodes (seeds 300000-300299)
#   adaptive_te_distill300_b0.5_stale_0.2  the same image with the trigger
# and their matched rules fixed_k{30,40,50,70,100}_te, all on seeds 200000-200199
# (the first 50 reused from the 50-seed files, same numerics). The rule is
# results/stale/select.py: the largest paired margin over the matched rule.
# A chosen policy without a test row then runs once on the test seeds; one that
# has a test row keeps it (not rerun), and the note says it was chosen after
# that row was seen.
# Portable numerics, one thread; every step resumable.
#   bash results/distill/val200.sh labels SEED_START   100 more label episodes into
#                                                      target/distill/<task>.labels.<SEED_START>.json
#   bash results/distill/val200.sh train               distilled300 runs and images (biases 0.5, 1)
#   bash results/distill/val200.sh rules | tested | new   the 200-seed validation rows: the rules, the
#                                                      two candidates with test rows, the three new ones
#   bash results/distill/val200.sh test POLICY         a chosen new policy, once, on the test seeds
#   bash results/distill/val200.sh oracle I/2          the headroom: oracle_k50_te on the first 100
#                                                      validation seeds, shard I of 2 (then host-harness merge)
set -euo pipefail
cd "$(dirname "$0")/../.."
H=${HOST_HARNESS:-target/release/host-harness}
run=(--numerics portable --threads 1)
task=sim_insertion_human
labels=target/distill/$task.labels.json,target/distill/$task.labels.300100.json,target/distill/$task.labels.300200.json
image() { echo "target/distill/${task}_distill300_b$1.f32.ksel"; }
val=(--episodes 200 --seed-start 200000 --resume)
case ${1:?usage: val200.sh labels SEED_START | train | rules | tested | new | test POLICY | oracle I/2} in
  labels)
    start=${2:?seed start}
    out=target/distill/$task.labels.$start.json
    resume=(); [ -f "$out" ] && resume=(--resume)
    "$H" "${run[@]}" oracle-labels --task "$task" --base 50 --episodes 100 --seed-start "$start" \
      --out "$out" "${resume[@]}" ;;
  train)
    for bias in 0.5 1; do
      dir=target/distill/${task}_distill300_b$bias
      [ -d "$dir" ] || "$H" "${run[@]}" distill-selector --task "$task" --labels "$labels" --out "$dir" \
        --length-bias "$bias"
      cp "$dir/distill.json" "results/distill/${task}_distill300_b$bias.distill.json"
      [ -f "$(image "$bias")" ] || "$H" export --selector "$dir" --format f32 --out "$(image "$bias")"
    done ;;
  rules)
    "$H" "${run[@]}" eval --task "$task" --policies fixed_k30_te,fixed_k40_te,fixed_k50_te,fixed_k70_te,fixed_k100_te \
      "${val[@]}" --out "results/distill/${task}_val200_rules.json" ;;
  tested)
    pols="stale_cut_0.2_k50_te,adaptive_te_distill_b0.5=weights/selector/$task.distill.f32.ksel"
    "$H" "${run[@]}" eval --task "$task" --policies "$pols" "${val[@]}" --out "results/distill/${task}_val200.json" ;;
  new)
    pols="adaptive_te_distill300_b0.5=$(image 0.5),adaptive_te_distill300_b1=$(image 1)"
    pols+=",adaptive_te_distill300_b0.5_stale_0.2=$(image 0.5)"
    "$H" "${run[@]}" eval --task "$task" --policies "$pols" "${val[@]}" --out "results/distill/${task}_val200_new.json" ;;
  test)
    policy=${2:?policy, e.g. adaptive_te_distill300_b1}
    bias=$(sed -E 's/^adaptive_te_distill300_b([0-9.]+).*/\1/' <<< "$policy")
    name=$(sed -E 's/^adaptive_te_(distill300)_b[0-9.]+/adaptive_te_\1/' <<< "$policy")
    "$H" "${run[@]}" eval --task "$task" --policies "$name=$(image "$bias")" \
      --episodes 200 --seed-start 100000 --out "results/$task/eval.json" --resume ;;
  oracle)
    shard=${2:?shard, 0/2 or 1/2}
    resume=(); [ -f "results/distill/${task}_oracle_val.shard-${shard%/*}-of-${shard#*/}.json" ] && resume=(--resume)
    "$H" "${run[@]}" eval --task "$task" --policies oracle_k50_te --episodes 100 --seed-start 200000 \
      --shard "$shard" --out "results/distill/${task}_oracle_val.json" "${resume[@]}" ;;
  *) echo "mode must be labels, train, rules, tested, new, test or oracle, not $1" >&2; exit 2 ;;
esac
