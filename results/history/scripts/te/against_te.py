#!/usr/bin/env python3
"""Each task's chosen adaptive policy against temporal ensembling on the same
test seeds (issue 28's "against TE" target: at least TE's success at no more
than 1/20 of its queries). TE is read from results/<task>/eval.json, or else
from the shard files results/te/<task>.shard-*.json while they run; the
chosen policy is results/stale/selector_choice.txt's (the trigger where that
file names no task). Paired on the seeds both have; McNemar exact p.
Usage: python3 results/te/against_te.py   (from the repository root)"""
raise SystemExit(f"{__file__}: superseded by host-harness (table, frontier, choose) and experiments/*.toml; kept as a record")
import glob
import json
import sys
import os
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from paired import mcnemar  # noqa: E402

sys.path.insert(0, "results/stale")
from choice import validation_choices  # noqa: E402

TASKS = ["sim_transfer_cube_scripted", "sim_transfer_cube_human", "sim_insertion_scripted", "sim_insertion_human"]


def te_episodes(task, policies):
    if "temporal_ensemble" in policies:
        return policies["temporal_ensemble"]["per_episode"], f"results/{task}/eval.json"
    episodes = []
    for path in sorted(glob.glob(f"results/te/{task}.shard-*.json")):
        episodes += json.load(open(path))["policies"]["temporal_ensemble"]["per_episode"]
    return episodes, "results/te shards (running)"


picks = validation_choices()
print("| task | TE: successes (queries) | chosen policy: successes (queries) on the same seeds | paired | McNemar p | queries vs TE's | TE from |")
print("|---|---|---|---|---|---|---|")
for task in TASKS:
    policies = json.load(open(f"results/{task}/eval.json"))["policies"]
    te, source = te_episodes(task, policies)
    if not te:
        print(f"| {task} | not run | | | | | |")
        continue
    name = picks.get(task) or next(n for n in policies if n.startswith("stale_cut_"))
    mine = {e["seed"]: e for e in policies[name]["per_episode"]}
    pairs = [(mine[e["seed"]], e) for e in te if e["seed"] in mine]
    won = sum(a["success"] and not b["success"] for a, b in pairs)
    lost = sum(b["success"] and not a["success"] for a, b in pairs)
    qa = sum(a["queries"] for a, _ in pairs) / len(pairs)
    qb = sum(b["queries"] for _, b in pairs) / len(pairs)
    print(f"| {task} | {sum(b['success'] for _, b in pairs)}/{len(pairs)} ({qb:.0f}) | `{name}` "
          f"{sum(a['success'] for a, _ in pairs)}/{len(pairs)} ({qa:.1f}) | +{won}/-{lost} | {mcnemar(won, lost):.3f} "
          f"| 1/{qb / qa:.0f} | {source} |")
