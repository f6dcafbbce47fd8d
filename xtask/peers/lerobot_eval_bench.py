"""LeRobot's evaluation of one ACT policy on gym-aloha, timed, for
`cargo xtask bench-peers --lerobot-eval`.

Three ways:
* `cli`: the `lerobot-eval` command as a user runs it (it also renders
  videos of the first 10 episodes);
* `loop`: the same functions `lerobot-eval` calls (make_env, the policy's
  processors, eval_policy) with no video, so that the time is the
  rollouts' alone;
* `equal`: the work host-harness does, in Python. The same LeRobot policy
  and processors, gym-aloha's physics and task stepped directly (its
  env.step would render three cameras every step), and only the `top`
  camera rendered, at the steps where the policy reads an observation
  (its action queue is empty). Everything else as in `loop`.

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


def run_equal(args) -> dict:
    import torch

    from lerobot.envs.configs import AlohaEnv
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.constants import ACTION

    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    env_cfg = AlohaEnv(task=args.task)
    envs = make_env(env_cfg, n_envs=1, use_async_envs=False)
    vector_env = next(iter(next(iter(envs.values())).values()))
    aloha = vector_env.envs[0].unwrapped  # gym_aloha.env.AlohaEnv
    steps = vector_env.call("_max_episode_steps")[0]
    policy = ACTPolicy.from_pretrained(args.policy)
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=args.policy)
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy.config)
    setup = time.perf_counter() - start
    identical_steps = check_direct_steps(aloha, args.seed)
    physics, task = aloha._env.physics, aloha._env.task

    start = time.perf_counter()
    successes, renders = 0, 0
    seconds = {"render": 0.0, "policy": 0.0, "physics": 0.0}  # where the loop's time goes
    clock = time.perf_counter
    for episode in range(args.episodes):
        seed = args.seed + episode
        reset_without_render(aloha, seed)
        policy.reset()
        best_reward, batch = 0.0, None
        for step in range(steps):
            t0 = clock()
            if step % policy.config.n_action_steps == 0:
                # The policy's action queue is empty: it reads this observation.
                observation = {
                    "pixels": {"top": physics.render(height=480, width=640, camera_id="top").copy()},
                    "agent_pos": task.get_qpos(physics),
                }
                renders += 1
                seconds["render"] += clock() - t0
                t0 = clock()
                batch = preprocess_observation(observation)
                batch["task"] = [""]
                batch = pre(env_pre(batch))  # the order of eval_policy's rollout
            with torch.inference_mode():
                action = policy.select_action(batch)
            action = env_post({ACTION: post(action)})[ACTION].to("cpu").numpy()[0]
            t1 = clock()
            seconds["policy"] += t1 - t0
            best_reward = max(best_reward, step_without_render(aloha, action))
            seconds["physics"] += clock() - t1
        successes += int(best_reward == task.max_reward)
    loop = time.perf_counter() - start
    return {
        "episodes": args.episodes,
        "setup_s": setup,
        "loop_s": loop,
        "pc_success": 100.0 * successes / args.episodes,
        "renders_per_episode": renders / args.episodes,
        "seconds_per_episode": {k: v / args.episodes for k, v in seconds.items()},
        "steps_per_episode": steps,
        "videos": "none",
        "direct_steps_equal_env_step": identical_steps,
    }


def reset_without_render(aloha, seed: int) -> None:
    """gym-aloha's reset (AlohaEnv.reset, then control.Environment.reset)
    without the three camera renders of its first observation."""
    import numpy as np
    from gym_aloha.tasks.sim import BOX_POSE
    from gym_aloha.utils import sample_box_pose, sample_insertion_pose

    task, physics = aloha._env.task, aloha._env.physics
    task.random.seed(seed)
    task._random = np.random.RandomState(seed)
    if aloha.task == "transfer_cube":
        BOX_POSE[0] = sample_box_pose(seed)
    else:
        BOX_POSE[0] = np.concatenate(sample_insertion_pose(seed))
    with physics.reset_context():
        task.initialize_episode(physics)


def step_without_render(aloha, action) -> float:
    """control.Environment.step without its observation; returns the reward."""
    dm_env = aloha._env
    dm_env.task.before_step(action, dm_env.physics)
    dm_env.physics.step(dm_env._n_sub_steps)
    dm_env.task.after_step(dm_env.physics)
    return dm_env.task.get_reward(dm_env.physics)


def check_direct_steps(aloha, seed: int, steps: int = 10) -> int:
    """Runs `steps` actions through gym-aloha's reset and env.step, then the
    same through the render-free reset and step, and fails unless joint
    positions and rewards are bit-identical. Returns `steps`."""
    import numpy as np

    aloha.reset(seed=seed)
    start = aloha._env.task.get_qpos(aloha._env.physics)
    actions = [start + 0.05 * np.sin(0.3 * i + np.arange(start.size)) for i in range(steps)]
    through_env = []
    for action in actions:
        _, reward, _, _, _ = aloha.step(action)
        through_env.append((aloha._env.physics.data.qpos.copy(), reward))
    reset_without_render(aloha, seed)
    for i, action in enumerate(actions):
        reward = step_without_render(aloha, action)
        qpos, env_reward = through_env[i]
        if not (np.array_equal(qpos, aloha._env.physics.data.qpos) and reward == env_reward):
            raise SystemExit(f"the render-free step differs from gym-aloha's env.step at step {i}")
    return steps


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mode", choices=["cli", "loop", "equal"], required=True)
    ap.add_argument("--policy", required=True)
    ap.add_argument("--task", default="AlohaTransferCube-v0")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--seed", type=int, default=900000)
    ap.add_argument("--threads", type=int, default=int(os.environ.get("OMP_NUM_THREADS", "2")))
    ap.add_argument("--work", required=True)
    args = ap.parse_args()
    result = {"cli": run_cli, "loop": run_loop, "equal": run_equal}[args.mode](args)
    import lerobot
    import torch

    result.update({"lerobot": getattr(lerobot, "__version__", "0.6.1"), "torch": torch.__version__,
                   "threads": args.threads, "task": args.task, "seed": args.seed,
                   "mujoco_gl": os.environ.get("MUJOCO_GL")})
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
