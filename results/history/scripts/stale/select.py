#!/usr/bin/env python3
"""Chooses the stale-plan trigger per task on the validation seeds (issue 28).

For every stale_cut_<x>_k<N>_te row and every adaptive row (a selector,
alone or with the trigger: adaptive_te_stale_<x>) of the validation files,
its matched
frontier point is the fixed_k<N>_te rule with the fewest queries at or above
the row's, on the same seeds (the rules come from the same file or from
results/<task>/oracle_validation.json, same seeds and numerics). The chosen
policy is the one with the largest paired margin (won - lost) over its
matched rule; ties go to fewer queries. Usage: select.py VAL.json [MORE.json ...]
(a row name found in several files is read from the first).
"""
raise SystemExit(f"{__file__}: superseded by host-harness (table, frontier, choose) and experiments/*.toml; kept as a record")
import json
import sys
import os
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from paired import mcnemar  # noqa: E402


def load(paths):
    rows = {}
    for p in paths:
        doc = json.load(open(p))
        for name, pol in doc["policies"].items():
            rows.setdefault(name, {e["seed"]: e for e in pol["per_episode"]})
    return rows


def main():
    rows = load(sys.argv[1:])
    rules = {n: r for n, r in rows.items() if n.startswith("fixed_k") and n.endswith("_te")}
    q = lambda r: sum(e["queries"] for e in r.values()) / len(r)
    s = lambda r: sum(e["success"] for e in r.values())
    best = None
    for name, r in sorted(rows.items()):
        if not (name.startswith("stale_cut_") or name.startswith("adaptive")):
            continue
        seeds = set(r)
        cands = [(q(rules[m]), m) for m in rules if set(rules[m]) >= seeds and q(rules[m]) >= q(r) - 1e-9]
        if not cands:
            print(f"{name}: {s(r)}/{len(r)} at {q(r):.1f} queries, no rule at or above its queries")
            continue
        _, m = min(cands)
        won = sum(1 for x in seeds if r[x]["success"] and not rules[m][x]["success"])
        lost = sum(1 for x in seeds if rules[m][x]["success"] and not r[x]["success"])
        print(f"{name}: {s(r)}/{len(r)} at {q(r):.1f} q vs {m} {sum(rules[m][x]['success'] for x in seeds)} "
              f"at {q(rules[m]):.0f}: +{won}/-{lost}, p={mcnemar(won, lost):.2f}")
        key = (won - lost, -q(r))
        if best is None or key > best[0]:
            best = (key, name)
    if best:
        print(f"chosen: {best[1]}")


main()
