#!/usr/bin/env python3
"""Each row of the committed table, on oneDNN's kernels (results/<task>/eval.json,
from results/onednn/runs.sh), against the same policy in the table before it
on ATen's kernels (results/history/aten/<task>/eval.json), paired by seed on
the seeds both hold. The two differ only in ACT's float bits, so the paired differences are
what a change of numerics alone does to a row: the noise floor below which
no gain between two policies means anything. Rows still running are paired
on the episodes they have; TE shards in results/onednn/te/ are read until
they are merged.
Usage: python3 results/onednn/against_aten.py [--markdown FILE]   (from the repository root)"""
raise SystemExit(f"{__file__}: superseded by host-harness (table, frontier, choose) and experiments/*.toml; kept as a record")
import glob
import json
import sys
import os
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from paired import mcnemar  # noqa: E402

TASKS = ["sim_transfer_cube_scripted", "sim_transfer_cube_human", "sim_insertion_scripted", "sim_insertion_human"]
ONEDNN = "results/{task}/eval.json"
ATEN = "results/history/aten/{task}/eval.json"


def onednn_policies(task):
    """The re-run's policies, with TE from its shards while they are unmerged."""
    try:
        policies = dict(json.load(open(ONEDNN.format(task=task)))["policies"])
    except FileNotFoundError:
        policies = {}
    if "temporal_ensemble" not in policies:
        episodes = []
        for path in sorted(glob.glob(f"results/onednn/te/{task}.shard-*.json")):
            episodes += json.load(open(path))["policies"].get("temporal_ensemble", {}).get("per_episode", [])
        if episodes:
            policies["temporal_ensemble"] = {"per_episode": episodes}
    return policies


def rows():
    total_won = total_lost = total_pairs = identical = 0
    lines = []
    for task in TASKS:
        aten = json.load(open(ATEN.format(task=task)))["policies"]
        for name, policy in sorted(onednn_policies(task).items()):
            if name not in aten:
                continue
            old = {e["seed"]: e for e in aten[name]["per_episode"]}
            pairs = [(old[e["seed"]], e) for e in policy["per_episode"] if e["seed"] in old]
            if not pairs:
                continue
            won = sum(b["success"] and not a["success"] for a, b in pairs)
            lost = sum(a["success"] and not b["success"] for a, b in pairs)
            same = sum(a["targets_hash"] == b["targets_hash"] for a, b in pairs)
            same_ks = sum(a["ks"] == b["ks"] for a, b in pairs)
            qa = sum(a["queries"] for a, _ in pairs) / len(pairs)
            qb = sum(b["queries"] for _, b in pairs) / len(pairs)
            total_won, total_lost, total_pairs, identical = total_won + won, total_lost + lost, total_pairs + len(pairs), identical + same
            lines.append(
                f"| {task} | {name} | {len(pairs)} | {sum(a['success'] for a, _ in pairs)} ({qa:.1f}) "
                f"| {sum(b['success'] for _, b in pairs)} ({qb:.1f}) | +{won}/−{lost} | {mcnemar(won, lost):.3f} | {same} | {same_ks} |"
            )
    head = [
        "| task | policy | paired episodes | ATen: successes (queries) | oneDNN: successes (queries) | oneDNN vs ATen | McNemar p | episodes with identical targets | episodes with the same k' sequence |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    foot = [
        "",
        f"All rows together: {total_pairs} paired episodes, +{total_won}/−{total_lost} "
        f"(McNemar p = {mcnemar(total_won, total_lost):.3f}); "
        f"{total_won + total_lost} episodes ({100 * (total_won + total_lost) / max(total_pairs, 1):.1f} %) change outcome, "
        f"{identical} keep every joint target bit for bit.",
    ]
    return head + lines + foot


def main():
    text = "\n".join(rows()) + "\n"
    print(text, end="")
    if len(sys.argv) == 3 and sys.argv[1] == "--markdown":
        with open(sys.argv[2], "w") as f:
            f.write(text)


if __name__ == "__main__":
    main()
