"""Episodes per minute of `host-harness eval` on ATen's kernels, on oneDNN's
(`--act-kernels onednn`) and on OpenVINO (`--act-kernels openvino`), one
machine, one run (issue 30, ask 4).

    python3 results/bench/eval_throughput.py [--rounds 3]

Times whole `eval` processes of sim_transfer_cube_human (portable numerics,
one thread) for `fixed_k10_te` (40 ACT queries an episode) and
`temporal_ensemble` (400), on seeds 900000+ (neither the test nor the
validation range). Rounds rotate the kernel order (A B C, B C A, C A B) so
that a drift of the machine hits all alike. Writes
results/bench/eval_throughput.json.
"""

import argparse
import json
import os
import shutil
import subprocess
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
HARNESS = os.path.join(ROOT, "target", "release", "host-harness")
SCRATCH = os.path.join(ROOT, "target", "throughput")
RUNS = [("fixed_k10_te", 8), ("temporal_ensemble", 3)]
TASK = "sim_transfer_cube_human"
KERNELS = ["aten", "onednn", "openvino"]


def run(kernels, policy, episodes, tag):
    out = os.path.join(SCRATCH, f"{tag}-{kernels}-{policy}.json")
    if os.path.exists(out):
        os.remove(out)
    env = {k: v for k, v in os.environ.items() if k not in ("KSEL_NUMERICS", "KSEL_ACT_KERNELS")}
    cmd = [HARNESS, "--numerics", "portable", "--threads", "1", "--act-kernels", kernels, "eval", "--task", TASK,
           "--policies", policy, "--episodes", str(episodes), "--seed-start", "900000", "--out", out]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seconds = time.perf_counter() - start
    doc = json.load(open(out))
    p = doc["policies"][policy]
    successes = sum(1 for e in p["per_episode"] if e["success"])
    queries = sum(e["queries"] for e in p["per_episode"])
    return {"seconds": seconds, "episodes": episodes, "successes": successes, "queries": queries,
            "numerics": p["numerics"]["probe"]}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    shutil.rmtree(SCRATCH, ignore_errors=True)
    os.makedirs(SCRATCH)
    rows = {}
    for r in range(args.rounds):
        order = KERNELS[r % len(KERNELS):] + KERNELS[:r % len(KERNELS)]
        for policy, episodes in RUNS:
            for kernels in order:
                got = run(kernels, policy, episodes, f"round{r}")
                rows.setdefault((policy, kernels), []).append(got)
                print(f"round {r + 1}: {policy} on {kernels}: {got['seconds']:.1f} s for {episodes} episodes",
                      flush=True)
    out = {"about": __doc__.strip().splitlines()[0], "task": TASK, "threads": 1, "rounds": args.rounds,
           "command": f"python3 results/bench/eval_throughput.py --rounds {args.rounds}", "policies": {}}
    for policy, _ in RUNS:
        entry = {}
        for kernels in KERNELS:
            runs = rows[(policy, kernels)]
            seconds = sum(x["seconds"] for x in runs)
            episodes = sum(x["episodes"] for x in runs)
            entry[kernels] = {"episodes_per_minute": episodes * 60.0 / seconds, "seconds": seconds,
                              "episodes": episodes, "successes": sum(x["successes"] for x in runs),
                              "queries": sum(x["queries"] for x in runs), "probe": runs[0]["numerics"],
                              "runs": runs}
        base = entry["aten"]["episodes_per_minute"]
        entry["speedup"] = {k: entry[k]["episodes_per_minute"] / base for k in KERNELS if k != "aten"}
        out["policies"][policy] = entry
        print(f"{policy}: " + ", ".join(f"{k} {entry[k]['episodes_per_minute']:.2f}" for k in KERNELS)
              + " episodes/min; vs aten " + ", ".join(f"{k} {v:.2f}x" for k, v in entry["speedup"].items()))
    with open(os.path.join(ROOT, "results", "bench", "eval_throughput.json"), "w") as f:
        json.dump(out, f, indent=2)
        f.write("\n")


if __name__ == "__main__":
    main()
