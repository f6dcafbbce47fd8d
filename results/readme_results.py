#!/usr/bin/env python3
"""Writes the README's results block (between the readme-results markers)
from results/<task>/eval.json: vanilla ACT, each shipped selector beside its
matched frontier point (the fixed_k<N>_te rule with the fewest ACT queries
per episode at or above the selector's, on the same seeds; the rule
`host-harness frontier` and `table` use), the stale-plan trigger chosen on
the validation seeds (the one stale_cut_* row of the task's file) beside its
matched point, and the best fixed_k<N>_te.
Usage: python3 results/readme_results.py   (from the repository root)"""
import json
import sys
import re
import os
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from paired import mcnemar  # noqa: E402

TASKS = [("transfer-scripted", "sim_transfer_cube_scripted"), ("transfer-human", "sim_transfer_cube_human"),
         ("insertion-scripted", "sim_insertion_scripted"), ("insertion-human", "sim_insertion_human")]


def fmt_p(p):
    return f"{p:.1e}" if p < 1e-3 else f"{p:.3f}"


def outcomes(p):
    return {e["seed"]: e["success"] for e in p["per_episode"]}


def matched_rule(doc, name):
    """The fixed_k<N>_te rule with the fewest queries at or above policy
    `name`'s on its seeds (ties to the larger N), or None."""
    p = doc["policies"][name]
    mine = outcomes(p)
    rules = sorted((r["mean_act_queries"], -int(n[len("fixed_k"):-len("_te")]), n) for n, r in doc["policies"].items()
                   if re.fullmatch(r"fixed_k\d+_te", n) and set(mine) <= set(outcomes(r))
                   and r["mean_act_queries"] >= p["mean_act_queries"])
    return rules[0][2] if rules else None


def won_lost(doc, name):
    """(won, lost) of policy `name` against its matched rule, or None."""
    rule = matched_rule(doc, name)
    if rule is None:
        return None
    mine, theirs = outcomes(doc["policies"][name]), outcomes(doc["policies"][rule])
    return (sum(1 for s in mine if mine[s] and not theirs[s]), sum(1 for s in mine if theirs[s] and not mine[s]))


def matched(doc, name):
    rule = matched_rule(doc, name)
    if rule is None:
        return "none at this budget"
    won, lost = won_lost(doc, name)
    theirs = outcomes(doc["policies"][rule])
    rs = sum(theirs[s] for s in outcomes(doc["policies"][name]))
    return f"`{rule}` {rs} ({doc['policies'][rule]['mean_act_queries']:.0f}): +{won}/\u2212{lost}, p = {fmt_p(mcnemar(won, lost))}"


def cell(p):
    return f"{p['successes']}/{p['episodes']} ({p['mean_act_queries']:.1f})"


def stale_of(pol):
    """The task's stale-plan trigger row (one per task, chosen on validation)."""
    names = [n for n in pol if n.startswith("stale_cut_")]
    return names[0] if len(names) == 1 else None


rows = ["| task | vanilla ACT (queries) | `adaptive_f32` (queries) | its matched rule: successes (queries), paired, McNemar p "
        "| `adaptive_te` (queries) | its matched rule | stale-plan trigger (queries) | its matched rule "
        "| best `fixed_k<N>_te` (queries) |", "|---|---|---|---|---|---|---|---|---|"]
for label, task in TASKS:
    doc = json.load(open(f"results/{task}/eval.json"))
    pol = doc["policies"]
    te_rules = [(p["successes"], -p["mean_act_queries"], n) for n, p in pol.items()
                if re.fullmatch(r"fixed_k\d+_te", n) and p["episodes"] == pol["fixed_k100"]["episodes"]]
    best = max(te_rules)[2] if te_rules else None
    f32 = pol.get("adaptive_f32")
    te = pol.get("adaptive_te")
    rows.append(" | ".join([
        f"| {label}", cell(pol["fixed_k100"]),
        cell(f32) if f32 else "-", matched(doc, "adaptive_f32") if f32 else "-",
        cell(te) if te else "-", matched(doc, "adaptive_te") if te else "-",
        f"`{stale_of(pol)}` {cell(pol[stale_of(pol)])}" if stale_of(pol) else "-",
        matched(doc, stale_of(pol)) if stale_of(pol) else "-",
        f"`{best}` {cell(pol[best])}" if best else "-"]) + " |")

sys.path.insert(0, "results/stale")
from choice import validation_choices  # noqa: E402

CHOSEN = validation_choices()

# Pooled over the four tasks, one policy per task, chosen by a rule fixed
# before looking: adaptive_f32 everywhere; adaptive_te where one is shipped;
# the trigger; and the validation choice over all of them (the trigger where
# selector_choice.txt names no task).
for label, pick in [("`adaptive_f32` on every task", lambda task, pol: "adaptive_f32"),
                    ("`adaptive_te` where shipped, else `adaptive_f32`",
                     lambda task, pol: "adaptive_te" if "adaptive_te" in pol else "adaptive_f32"),
                    ("the stale-plan trigger", lambda task, pol: stale_of(pol)),
                    ("one policy per task chosen on validation (results/stale/selector_choice.txt)",
                     lambda task, pol: CHOSEN.get(task, stale_of(pol)))]:
    won = lost = 0
    for _, task in TASKS:
        doc = json.load(open(f"results/{task}/eval.json"))
        name = pick(task, doc["policies"])
        wl = won_lost(doc, name) if name else None
        if wl:
            won, lost = won + wl[0], lost + wl[1]
    rows.append("")
    rows.append(f"Pooled against the matched points, {label}: +{won}/\u2212{lost}, McNemar p = {fmt_p(mcnemar(won, lost))}.")

# The two bars for the one policy per task: its matched frontier
# point, and temporal ensembling on the same seeds (from the eval file, or
# from results/te's shards while they run) at no more than 1/20 of TE's queries.
import glob  # noqa: E402

rows += ["", "| task | chosen on validation: successes (queries) | its matched rule | temporal ensembling on the same seeds "
         "(queries) | paired vs TE | at least TE's success, at most 1/20 of its queries |", "|---|---|---|---|---|---|"]
for label, task in TASKS:
    doc = json.load(open(f"results/{task}/eval.json"))
    pol = doc["policies"]
    name = CHOSEN.get(task, stale_of(pol))
    mine = outcomes(pol[name])
    if "temporal_ensemble" in pol:
        te, source = pol["temporal_ensemble"]["per_episode"], ""
    else:
        te = [e for f in sorted(glob.glob(f"results/te/{task}.shard-*.json"))
              for e in json.load(open(f))["policies"]["temporal_ensemble"]["per_episode"]]
        source = f", partial: {len(te)} of {len(mine)} seeds" if te else ""
    if te:
        pairs = [(mine[e["seed"]], e["success"]) for e in te if e["seed"] in mine]
        won, lost = sum(a and not b for a, b in pairs), sum(b and not a for a, b in pairs)
        te_q = sum(e["queries"] for e in te) / len(te)
        q = pol[name]["mean_act_queries"]
        mine_n, te_n = sum(a for a, _ in pairs), sum(b for _, b in pairs)
        verdict = f"{'yes' if mine_n >= te_n and q <= te_q / 20 else 'no'} ({mine_n} vs {te_n}, 1/{te_q / q:.0f} of its queries)"
        if source:
            verdict = "so far " + verdict
        te_cells = [f"{te_n}/{len(pairs)} ({te_q:.0f}{source})", f"+{won}/\u2212{lost}, p = {fmt_p(mcnemar(won, lost))}", verdict]
    elif pol[name]["successes"] == pol[name]["episodes"]:
        te_cells = ["not run", "-", "yes: every episode succeeds, so no TE row can be above it"]
    else:
        te_cells = ["not run", "-", "-"]
    rows.append(" | ".join([f"| {label}", f"`{name}` {cell(pol[name])}", matched(doc, name)] + te_cells) + " |")

text = open("README.md").read()
start, end = "<!-- readme-results -->\n", "<!-- /readme-results -->"
a, b = text.index(start) + len(start), text.index(end)
open("README.md", "w").write(text[:a] + "\n".join(rows) + "\n" + text[b:])
print("\n".join(rows))
