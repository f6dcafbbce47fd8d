#!/usr/bin/env python3
"""Each MCU row (stale_mcu_cut_*, adaptive_mcu*) against the host's row of the
same policy (stale_cut_*, adaptive_f32 / adaptive_te / ...) in
results/<task>/eval.json, seed by seed: episodes
identical bit for bit (the hash of every executed target), the same k'
sequence, and the successes on the MCU's seeds.
Usage: python3 results/stale/mcu_vs_host.py [results/<task>/eval.json ...]"""
raise SystemExit(f"{__file__}: superseded by host-harness (table, frontier, choose) and experiments/*.toml; kept as a record")
import glob
import json
import sys

files = sys.argv[1:] or sorted(glob.glob("results/sim_*/eval.json"))
print("| task | MCU: successes (queries) | host on the same seeds | episodes identical bit for bit | same k' sequence |")
print("|---|---|---|---|---|")
for path in files:
    doc = json.load(open(path))
    for name, mcu in sorted(doc["policies"].items()):
        if name.startswith("stale_mcu_cut_"):
            host_name = name.replace("stale_mcu_cut_", "stale_cut_")
        elif name.startswith("adaptive_mcu"):
            # The inverse of host-harness's mcu_name: adaptive_mcu[_te][_q8][_label].
            rest = name[len("adaptive_mcu"):]
            host_name = "adaptive" + (rest if rest.startswith(("_te", "_q8")) else "_f32" + rest)
        else:
            continue
        host = doc["policies"].get(host_name)
        if host is None:
            print(f"{doc['task']}: {name} has no host row", file=sys.stderr)
            continue
        by_seed = {e["seed"]: e for e in host["per_episode"]}
        pairs = [(e, by_seed[e["seed"]]) for e in mcu["per_episode"] if e["seed"] in by_seed]
        n = len(pairs)
        identical = sum(a["targets_hash"] == b["targets_hash"] and a["steps"] == b["steps"] for a, b in pairs)
        same_ks = sum(a["ks"] == b["ks"] for a, b in pairs)
        ms, hs = sum(a["success"] for a, _ in pairs), sum(b["success"] for _, b in pairs)
        q = sum(a["queries"] for a, _ in pairs) / max(n, 1)
        print(f"| {doc['task']} | `{name}` {ms}/{n} ({q:.1f}) | {hs}/{n} | {identical} | {same_ks} |")
