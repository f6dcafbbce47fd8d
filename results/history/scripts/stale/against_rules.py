#!/usr/bin/env python3
"""Paired comparison of one policy with every fixed_k<N>_te rule of an eval
file (same seeds): successes, queries, won/lost, exact McNemar p.
Usage: against_rules.py EVAL.json POLICY"""
raise SystemExit(f"{__file__}: superseded by host-harness (table, frontier, choose) and experiments/*.toml; kept as a record")
import json
import sys
import os
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from paired import mcnemar  # noqa: E402


doc = json.load(open(sys.argv[1]))["policies"]
me = {e["seed"]: e for e in doc[sys.argv[2]]["per_episode"]}
q = lambda r: sum(e["queries"] for e in r.values()) / len(r)
print(f"{sys.argv[2]}: {sum(e['success'] for e in me.values())}/{len(me)} at {q(me):.1f} queries")
rules = sorted((n for n in doc if n.startswith("fixed_k") and n.endswith("_te")), key=lambda n: -int(n[7:-3]))
for n in rules:
    r = {e["seed"]: e for e in doc[n]["per_episode"]}
    if not set(me) <= set(r):
        continue
    won = sum(1 for s in me if me[s]["success"] and not r[s]["success"])
    lost = sum(1 for s in me if r[s]["success"] and not me[s]["success"])
    print(f"  vs {n}: {sum(r[s]['success'] for s in me)} at {q(r):.0f}: +{won}/-{lost}, p={mcnemar(won, lost):.3f}")
