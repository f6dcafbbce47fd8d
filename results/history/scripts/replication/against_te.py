#!/usr/bin/env python3
"""Every row of the replication file results/replication/<task>.json against
temporal ensembling on the same replication seeds (results/replication/te.sh:
TE's shards in results/replication/te/, or its row once merged). Paired on
the seeds both have; McNemar exact p. Nothing here feeds a choice.
Usage: python3 results/replication/against_te.py TASK   (from the repository root)"""
raise SystemExit(f"{__file__}: superseded by host-harness (table, frontier, choose) and experiments/*.toml; kept as a record")
import glob
import json
import sys
import os
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from paired import mcnemar  # noqa: E402


def main():
    task = sys.argv[1]
    policies = json.load(open(f"results/replication/{task}.json"))["policies"]
    if "temporal_ensemble" in policies:
        te = policies["temporal_ensemble"]["per_episode"]
    else:
        te = [e for path in sorted(glob.glob(f"results/replication/te/{task}.shard-*.json"))
              for e in json.load(open(path))["policies"]["temporal_ensemble"]["per_episode"]]
    if not te:
        sys.exit(f"no TE episodes for {task}: run results/replication/te.sh first")
    te = {e["seed"]: e for e in te}
    print(f"TE on {len(te)} replication seeds ({min(te)} to {max(te)}): {sum(e['success'] for e in te.values())} "
          f"successes at {sum(e['queries'] for e in te.values()) / len(te):.0f} queries")
    print("| policy | successes (queries) on those seeds | TE | paired | McNemar p |")
    print("|---|---|---|---|---|")
    for name, pol in sorted(policies.items()):
        if name == "temporal_ensemble":
            continue
        pairs = [(e, te[e["seed"]]) for e in pol["per_episode"] if e["seed"] in te]
        won = sum(a["success"] and not b["success"] for a, b in pairs)
        lost = sum(b["success"] and not a["success"] for a, b in pairs)
        q = sum(a["queries"] for a, _ in pairs) / len(pairs)
        print(f"| `{name}` | {sum(a['success'] for a, _ in pairs)}/{len(pairs)} ({q:.1f}) "
              f"| {sum(b['success'] for _, b in pairs)} | +{won}/-{lost} | {mcnemar(won, lost):.2f} |")


if __name__ == "__main__":
    main()
