#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# Rewrites results/stale/selector_choice.txt: per task, results/stale/select.py
# over every validation file of that task (the triggers, the selectors, the
# selectors with the trigger, the distilled selectors), its output under a
# `== <task>: <command>` line. Validation seeds only (200000+). A task with a
# 200-seed validation (results/distill/<task>_val200*.json, val200.sh;
# results/budget/<task>_val200*.json, budget/runs.sh) is chosen on those
# files alone, so that no row is compared on other seeds.
# Usage: bash results/stale/choices.sh   (from anywhere)
set -euo pipefail
cd "$(dirname "$0")/../.."
out=results/stale/selector_choice.txt
tmp=$out.tmp
: > "$tmp"
for task in sim_insertion_scripted sim_insertion_human sim_transfer_cube_human; do
  files=()
  candidates=(results/stale/${task}_selector_val.json results/stale/${task}_val.json
              results/distill/${task}_val.json results/$task/oracle_validation.json)
  val200=(results/distill/${task}_val200.json results/distill/${task}_val200_new.json
          results/distill/${task}_val200_rules.json results/budget/${task}_val200.json
          results/budget/${task}_val200_rules.json)
  for f in "${val200[@]}"; do
    [ -f "$f" ] && { candidates=("${val200[@]}"); break; }
  done
  for f in "${candidates[@]}"; do
    [ -f "$f" ] && files+=("$f")
  done
  cmd="python3 results/stale/select.py ${files[*]}"
  echo "== $task: $cmd" >> "$tmp"
  $cmd >> "$tmp"
done
mv "$tmp" "$out"
cat "$out"
