"""LeRobot's evaluation of one ACT policy on gym-aloha, timed, for
`cargo xtask bench-peers --lerobot-eval`.

Two ways, both LeRobot's own code:
* `cli`: the `lerobot-eval` command as a user runs it (it also renders
  videos of the first 10 episodes);
* `loop`: the same functions `lerobot-eval` calls (make_env, the policy's
  processors, eval_policy) with no video, so that the time is the
  rollouts' alone.

Prints one JSON object.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path


def run_cli(args) -> dict:
    out_dir = Path(args.work) / "lerobot-eval-cli"
    cmd = [
        str(Path(sys.executable).parent / "lerobot-eval"),
        f"--policy.path={args.policy}",
        "--env.type=aloha",
        f"--env.task={args.task}",
        f"--eval.n_episodes={args.episodes}",
        "--eval.batch_size=1",
        "--policy.device=cpu",
        f"--seed={args.seed}",
        f"--output_dir={out_dir}",
    ]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    info = json.loads((out_dir / "eval_info.json").read_text())
    overall = info.get("overall", info.get("aggregated", {}))
    return {
        "command": " ".join(cmd),
        "episodes": args.episodes,
        "wall_s": wall,
        "eval_s": overall.get("eval_s"),
        "pc_success": overall.get("pc_success"),
        "videos": "the first 10 episodes (lerobot-eval's default)",
    }


def run_loop(args) -> dict:
    import torch

    from lerobot.envs.configs import AlohaEnv
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy

    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    env_cfg = AlohaEnv(task=args.task)
    envs = make_env(env_cfg, n_envs=1, use_async_envs=False)
    policy = ACTPolicy.from_pretrained(args.policy)
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=args.policy)
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy.config)
    env = next(iter(next(iter(envs.values())).values()))
    setup = time.perf_counter() - start
    start = time.perf_counter()
    with torch.no_grad():
        info = eval_policy(env, policy, env_pre, env_post, pre, post, n_episodes=args.episodes,
                           max_episodes_rendered=0, start_seed=args.seed)
    loop = time.perf_counter() - start
    env.close()
    return {
        "episodes": args.episodes,
        "setup_s": setup,
        "loop_s": loop,
        "pc_success": info["aggregated"]["pc_success"],
        "videos": "none (max_episodes_rendered=0)",
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mode", choices=["cli", "loop"], required=True)
    ap.add_argument("--policy", required=True)
    ap.add_argument("--task", default="AlohaTransferCube-v0")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--seed", type=int, default=900000)
    ap.add_argument("--threads", type=int, default=int(os.environ.get("OMP_NUM_THREADS", "2")))
    ap.add_argument("--work", required=True)
    args = ap.parse_args()
    result = run_cli(args) if args.mode == "cli" else run_loop(args)
    import lerobot
    import torch

    result.update({"lerobot": getattr(lerobot, "__version__", "0.6.1"), "torch": torch.__version__,
                   "threads": args.threads, "task": args.task, "seed": args.seed,
                   "mujoco_gl": os.environ.get("MUJOCO_GL")})
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
