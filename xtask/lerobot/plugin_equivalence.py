"""`cargo xtask lerobot-plugin`: lerobot-eval with the ksel plugin against
host-harness eval, episode by episode (run in LeRobot's venv).

For each rule, `lerobot-eval --policy.type=ksel` runs the LeRobot ACT
(`--policy`, LeRobot's format) and `host-harness eval` runs the same ACT
imported (`--act`), on the same seeds. Each episode's k' sequence (the
plugin's decisions log, host-harness's per-episode `ks`) and outcome are
compared; the summary and every episode go to `--out` as JSON.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path


def lerobot_eval(args, rule: dict, work: Path) -> list[dict]:
    """Runs lerobot-eval with the plugin; returns its episodes."""
    out = work / f"lerobot-{rule['name']}"
    log = work / f"{rule['name']}.decisions.jsonl"
    log.unlink(missing_ok=True)
    cmd = [
        str(Path(sys.executable).parent / "lerobot-eval"),
        "--policy.type=ksel",
        f"--policy.act_path={args.policy}",
        f"--policy.rule={rule['rule']}",
        f"--policy.k={rule.get('k', 100)}",
        f"--policy.threshold={rule.get('threshold', 0.2)}",
        f"--policy.decisions_log={log}",
        "--policy.device=cpu",
        "--env.type=aloha",
        f"--env.task={args.gym_task}",
        f"--eval.n_episodes={rule['episodes']}",
        "--eval.batch_size=1",
        f"--seed={args.seed}",
        f"--output_dir={out}",
    ]
    if rule.get("image"):
        cmd.append(f"--policy.image={rule['image']}")
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    # lerobot 0.6.1: per-episode lists under per_task; one env, so episode
    # i ran seed `--seed` + i.
    metrics = json.loads((out / "eval_info.json").read_text())["per_task"][0]["metrics"]
    decisions = [json.loads(line) for line in log.read_text().splitlines()]
    return [
        {
            "seed": args.seed + i,
            "success": bool(success),
            "max_reward": int(metrics["max_rewards"][i]),
            "ks": decisions[i]["ks"] if i < len(decisions) else None,
        }
        for i, success in enumerate(metrics["successes"])
    ]


def harness_eval(args, rule: dict, work: Path) -> list[dict]:
    """Runs host-harness eval on the imported ACT; returns its episodes."""
    out = work / f"harness-{rule['name']}.json"
    out.unlink(missing_ok=True)
    policy = rule["harness_policy"]
    cmd = [
        args.harness,
        "eval",
        f"--task={args.task}",
        f"--act={args.act}",
        f"--policies={policy}",
        f"--episodes={rule['episodes']}",
        f"--seed-start={args.seed}",
        f"--out={out}",
    ]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    doc = json.loads(out.read_text())
    name = policy.split("=")[0]
    return [
        {"seed": ep["seed"], "success": bool(ep["success"]), "max_reward": ep["max_reward"], "ks": ep["ks"]}
        for ep in doc["policies"][name]["per_episode"]
    ]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", required=True, help="the LeRobot ACT folder")
    ap.add_argument("--act", required=True, help="the same ACT, imported by host-harness")
    ap.add_argument("--harness", required=True, help="the host-harness binary")
    ap.add_argument("--image", required=True, help="a selector image trained for this ACT")
    ap.add_argument("--random-image", required=True, help="a random-weight one, whose k' varies")
    ap.add_argument("--task", default="sim_transfer_cube_scripted")
    ap.add_argument("--gym-task", default="AlohaTransferCube-v0")
    ap.add_argument("--seed", type=int, default=910000)
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--work", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    rules = [
        {
            "name": "selector",
            "rule": "selector",
            "image": args.image,
            "harness_policy": f"adaptive_f32={args.image}",
            "episodes": args.episodes,
        },
        {
            "name": "selector_random",
            "rule": "selector",
            "image": args.random_image,
            "harness_policy": f"adaptive_f32_random={args.random_image}",
            "episodes": args.episodes,
        },
        {"name": "fixed_te", "rule": "fixed_te", "k": 30, "harness_policy": "fixed_k30_te", "episodes": 2},
        {
            "name": "trigger",
            "rule": "trigger",
            "k": 70,
            "threshold": 0.2,
            "harness_policy": "stale_cut_0.2_k70_te",
            "episodes": 2,
        },
    ]
    compared, differing = [], 0
    started = time.time()
    for rule in rules:
        ours = harness_eval(args, rule, work)
        theirs = lerobot_eval(args, rule, work)
        for a, b in zip(ours, theirs, strict=True):
            same = all(a[key] == b[key] for key in ("seed", "success", "max_reward", "ks"))
            differing += not same
            compared.append(
                {
                    "rule": rule["name"],
                    "seed": a["seed"],
                    "same": same,
                    "host_harness": {k: a[k] for k in ("success", "max_reward", "ks")},
                    "lerobot_eval": {k: b[k] for k in ("success", "max_reward", "ks")},
                }
            )
        print(f"plugin_equivalence: {rule['name']}: {len(ours)} episodes compared", flush=True)
    import lerobot
    import torch

    result = {
        "what": "lerobot-eval with the lerobot_policy_ksel plugin (--policy.type=ksel) against "
        "host-harness eval, on the same ACT (LeRobot's fixture, imported) and seeds; "
        "an episode differs when its outcome, its highest stage reward or its k' sequence differs",
        "episodes": len(compared),
        "episodes_differing": differing,
        "task": {"host_harness": args.task, "lerobot": args.gym_task},
        "seed_start": args.seed,
        "lerobot": lerobot.__version__,
        "torch": torch.__version__,
        "threads": os.environ.get("OMP_NUM_THREADS"),
        "wall_s": round(time.time() - started, 1),
        "compared": compared,
    }
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"plugin_equivalence: {differing} of {len(compared)} episodes differ")


if __name__ == "__main__":
    main()
