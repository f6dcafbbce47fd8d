#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# Every row of results/README.md's table, on the fast inference path:
# oneDNN's kernels (`--act-kernels onednn`, the default since issue 30 ask 5),
# portable numerics, one thread, into results/<task>/eval.json. Same ACTs,
# same selector images, same test seeds (100000+) as the table on ATen's
# kernels before it (results/history/aten/): a re-measurement of shipped
# artefacts under other numerics, not a new choice.
#
# oneDNN's portable numerics give the same bits on every AVX2 CPU checked
# (docs/numerics.md), so the parts may run in different sessions on
# different machines and still pair. Every part resumes after a kill.
#
# Parts, cheapest first:
#   rows   the 200-episode host rows: the fixed frontier fixed_k<N> and
#          fixed_k<N>_te (N in 100 70 50 40 30 20 10 5), the shipped
#          selectors and the chosen stale-plan trigger
#   mcu    the 20-episode rows with the selector or the trigger on the
#          firmware under QEMU
#   te     temporal ensembling, 200 episodes as the two shards te:0/2 and
#          te:1/2 in results/onednn/te/ (each may run in its own process;
#          te:I/N splits finer), then te-merge of one split's shards into
#          the task's file (TE costs 15 to 30 s an episode)
#
# Then: host-harness table --out results/README.md (results/onednn/README.md)
# Usage: bash results/onednn/runs.sh TASK [PART ...]   (PART: rows, mcu, te, te:I/N,
#        te-merge; default: rows mcu te)
set -euo pipefail
cd "$(dirname "$0")/../.."
H=${HOST_HARNESS:-target/release/host-harness}
task=${1:?usage: runs.sh TASK [rows|mcu|te ...]}
shift
parts=("$@")
[ ${#parts[@]} -gt 0 ] || parts=(rows mcu te)
expanded=()
for part in "${parts[@]}"; do
  if [ "$part" = te ]; then expanded+=(te:0/2 te:1/2 te-merge); else expanded+=("$part"); fi
done
parts=("${expanded[@]}")

w=weights/selector/$task
# The rows of the committed table beyond the fixed frontier, task by task.
case $task in
  sim_transfer_cube_scripted)
    host="adaptive_f32=$w.f32.ksel,stale_cut_0.2_k70_te"
    mcu_selectors=""
    mcu_triggers="stale_mcu_cut_0.2_k70_te" ;;
  sim_transfer_cube_human)
    host="adaptive_f32=$w.f32.ksel,adaptive_te=$w.te.f32.ksel,stale_cut_0.2_k50_te"
    mcu_selectors="adaptive_f32=$w.f32.ksel"
    mcu_triggers="stale_mcu_cut_0.2_k50_te" ;;
  sim_insertion_scripted)
    host="adaptive_f32=$w.f32.ksel,adaptive_te=$w.te.f32.ksel,adaptive_te_distill=$w.distill.f32.ksel,stale_cut_0.1_k70_te"
    mcu_selectors="adaptive_te_distill=$w.distill.f32.ksel"
    mcu_triggers="stale_mcu_cut_0.1_k70_te" ;;
  sim_insertion_human)
    host="adaptive_f32=$w.f32.ksel,adaptive_te=$w.te.f32.ksel,adaptive_te_distill=$w.distill.f32.ksel"
    host+=",adaptive_te_distill300=$w.distill300.f32.ksel,stale_cut_0.2_k50_te"
    mcu_selectors="adaptive_te_distill=$w.distill.f32.ksel,adaptive_te_distill300=$w.distill300.f32.ksel"
    mcu_triggers="stale_mcu_cut_0.2_k50_te" ;;
  *) echo "unknown task $task" >&2; exit 2 ;;
esac

frontier=()
for n in 100 70 50 40 30 20 10 5; do frontier+=("fixed_k$n" "fixed_k${n}_te"); done
out=results/$task/eval.json
numerics=(--numerics portable --threads 1 --act-kernels onednn)
mkdir -p "results/$task" results/onednn/te

# eval [--resume when OUT exists] ARGS...
run() {
  local file=$1; shift
  local resume=()
  [ -f "$file" ] && resume=(--resume)
  "$H" "${numerics[@]}" eval --task "$task" --seed-start 100000 --out "$file" "${resume[@]}" "$@"
}

for part in "${parts[@]}"; do
  case $part in
    rows)
      run "$out" --episodes 200 --policies "$(IFS=,; echo "${frontier[*]}"),$host" ;;
    mcu)
      [ -z "$mcu_selectors" ] || run "$out" --episodes 20 --executor mcu --policies "$mcu_selectors"
      run "$out" --episodes 20 --policies "$mcu_triggers" ;;
    te:*/*)
      shard=${part#te:}
      shard_file=results/onednn/te/$task.shard-${shard%/*}-of-${shard#*/}.json
      resume=()
      [ -f "$shard_file" ] && resume=(--resume)
      # eval writes the shard beside --out: $task.shard-I-of-N.json
      "$H" "${numerics[@]}" eval --task "$task" --policies temporal_ensemble \
        --episodes 200 --seed-start 100000 --shard "$shard" \
        --out "results/onednn/te/$task.json" "${resume[@]}" ;;
    te-merge)
      # Every shard of one split (te:I/N for one N); merge refuses a missing
      # or unfinished one.
      shopt -s nullglob
      shards=(results/onednn/te/"$task".shard-*-of-*.json)
      splits=$(printf '%s\n' "${shards[@]}" | sed 's/.*-of-//' | sort -u | wc -l)
      if [ "${#shards[@]}" -eq 0 ] || [ "$splits" -ne 1 ]; then
        echo "te-merge: want the shards of one split in results/onednn/te/, found: ${shards[*]:-none}" >&2; exit 2
      fi
      "$H" "${numerics[@]}" merge --out "$out" "${shards[@]}" ;;
    *) echo "unknown part $part (rows, mcu, te, te:I/N or te-merge)" >&2; exit 2 ;;
  esac
done
