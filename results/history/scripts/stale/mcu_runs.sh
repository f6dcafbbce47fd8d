#!/usr/bin/env bash
# Superseded: the rows this script made are re-expressed as experiment files
# (experiments/*.toml, `host-harness experiment run FILE`), and the
# comparisons it printed are host-harness commands (table, frontier, choose).
# Kept as the record of how the rows were first made; it no longer runs, so
# that nothing here writes into a live results file.
echo "$0: superseded by experiments/*.toml (host-harness experiment run FILE); kept as a record" >&2
exit 2
# The stale-plan trigger on the MCU (firmware under QEMU), the first 20 test
# seeds, into results/<task>/eval.json beside the host's row. Re-running it
# replaces the MCU row (the firmware changed: since its 10-chunk fallback
# buffer, the MCU's targets are the host's exact ensembling). Then
#   python3 results/stale/mcu_vs_host.py   compares each MCU episode with the host's.
# Usage: bash results/stale/mcu_runs.sh [TASK POLICY]...   (default: the four chosen triggers)
set -euo pipefail
cd "$(dirname "$0")/../.."
H=${HOST_HARNESS:-target/release/host-harness}
pairs=("$@")
[ ${#pairs[@]} -gt 0 ] || pairs=(
  sim_transfer_cube_scripted stale_mcu_cut_0.2_k70_te
  sim_transfer_cube_human stale_mcu_cut_0.2_k50_te
  sim_insertion_scripted stale_mcu_cut_0.1_k70_te
  sim_insertion_human stale_mcu_cut_0.2_k50_te)
for ((i = 0; i < ${#pairs[@]}; i += 2)); do
  task=${pairs[i]}; policy=${pairs[i+1]}
  out="results/$task/eval.json"
  stamp="target/mcu_runs/$task.$policy.started"
  # Drop the old row once; a rerun after a kill resumes the new one.
  if [ ! -f "$stamp" ]; then
    python3 - "$out" "$policy" <<'PY'
import json, sys
path, policy = sys.argv[1], sys.argv[2]
doc = json.load(open(path))
if doc["policies"].pop(policy, None) is not None:
    doc["mcnemar_p"] = {k: v for k, v in doc["mcnemar_p"].items() if not k.startswith(policy + "_vs_")}
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(doc, f, indent=2)
        f.write("\n")
    import os; os.replace(tmp, path)
    print(f"dropped the old {policy} row from {path}")
PY
    mkdir -p target/mcu_runs && touch "$stamp"
  fi
  "$H" --numerics portable --threads 1 eval --task "$task" --policies "$policy" \
    --episodes 20 --seed-start 100000 --out "$out" --resume
done
