#!/usr/bin/env python3
"""What the oracle's labels say about the headroom (issue 28, part 3).

Reads a task's oracle-labels files (target/distill/<task>.labels*.json:
bash results/distill/runs.sh labels TASK writes <task>.labels.json, and
results/distill/val200.sh labels START <task>.labels.START.json; 9 to 16 MB
each, so not committed: the commands rebuild them bit for bit under the same
numerics) and writes a small
summary beside this script, results/distill/<task>_labels_summary.json:

- how many decisions had every branch succeed, none, or some (only those
  can reward a choice by state);
- for each pair of neighbouring candidates, how often their branches agree
  (from one state, k' = 90 and k' = 100 differ by 10 steps of one plan);
- per candidate, its success share over the decisions where some branch
  succeeded (what always picking it would give).

Usage: python3 results/distill/labels_summary.py TASK
"""
import glob
import json
import sys
from collections import Counter

task = sys.argv[1]
paths = sorted(glob.glob(f"target/distill/{task}.labels*.json"))
if not paths:
    sys.exit(f"no labels for {task} under target/distill/ (bash results/distill/runs.sh labels {task})")
docs = [json.load(open(p)) for p in paths]
doc = docs[0]
if any(d["candidates"] != doc["candidates"] or d["base"] != doc["base"] for d in docs):
    sys.exit(f"{paths}: the files try other candidates or base rules")
doc["episodes"] = [e for d in docs for e in d["episodes"]]
ks = doc["candidates"]
decisions = [d for e in doc["episodes"] for d in e["decisions"]]
wins = [[o["success"] for o in d["outcomes"]] for d in decisions]
mixed = [w for w in wins if any(w) and not all(w)]
solvable = [w for w in wins if any(w)]
agree = {
    f"{ks[i]}-{ks[i + 1]}": sum(w[i] == w[i + 1] for w in wins) / len(wins) for i in range(len(ks) - 1)
}
summary = {
    "task": task,
    "labels": paths,
    "base": doc["base"],
    "episodes": len(doc["episodes"]),
    "oracle_successes": sum(e["record"]["success"] for e in doc["episodes"]),
    "decisions": len(decisions),
    "all_branches_succeed": sum(all(w) for w in wins),
    "no_branch_succeeds": sum(not any(w) for w in wins),
    "some_branches_succeed": len(mixed),
    "neighbouring_candidates_agree": agree,
    "success_share_when_solvable": {str(k): sum(w[i] for w in solvable) / len(solvable) for i, k in enumerate(ks)},
    "oracle_chose": {str(k): n for k, n in sorted(Counter(d["chosen"] for d in decisions).items())},
    "patterns_of_mixed_decisions": {
        "".join("1" if x else "0" for x in p): n
        for p, n in Counter(tuple(w) for w in mixed).most_common()
    },
}
out = f"results/distill/{task}_labels_summary.json"
json.dump(summary, open(out, "w"), indent=1)
print(json.dumps({k: v for k, v in summary.items() if k != "patterns_of_mixed_decisions"}, indent=1))
print(f"wrote {out}")
