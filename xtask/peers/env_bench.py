"""The ALOHA simulation through gym-aloha (dm_control), measured the way
`host-harness bench env` measures the Rust one (`cargo xtask bench-peers`).

Replays the demonstration actions and object poses host-harness exported
(`bench env --actions-out`), so both sides simulate the same contacts:
  * physics only: per control step the task's `before_step`, the
    environment's 10 physics substeps, `after_step` and the reward (what
    dm_control's `Environment.step` does, minus the observation);
  * rendering `top` every control step at 120x160 and 480x640 without
    shadows or MSAA, and at 480x640 with the scene's shadows and 4x MSAA;
  * gym-aloha's own `env.step` with pixel observations (three 480x640
    cameras rendered as shipped, `top` returned).

Usage: MUJOCO_GL=egl python env_bench.py ACTIONS_JSON OUT_JSON [physics_steps render_steps]
"""
import json
import sys
import time

import numpy as np
from gym_aloha.env import AlohaEnv
from gym_aloha.tasks import sim


def make_env(task, objects, plain):
    env = AlohaEnv(task, obs_type="pixels")
    if plain:
        physics = env._env.physics
        physics.model.light_castshadow[:] = 0
        physics.model.vis.quality.offsamples = 0
    sim.BOX_POSE[0] = np.asarray(objects, dtype=np.float64)
    env._env.reset()
    return env


def control_step(env, action):
    """dm_control's Environment.step without the observation."""
    inner = env._env
    inner.task.before_step(action, inner.physics)
    for _ in range(inner._n_sub_steps):
        inner.physics.step()
    inner.task.after_step(inner.physics)
    return inner.task.get_reward(inner.physics)


def max_reward(task, episode):
    """The replay's highest stage reward: 4 when gym-aloha's physics agrees
    with the Rust simulation that the demonstration succeeds."""
    env = make_env(task, episode["objects"], plain=True)
    return max(control_step(env, np.asarray(a, dtype=np.float64)) for a in episode["actions"])


def measure(task, episode, steps, render=None, plain=True):
    env = make_env(task, episode["objects"], plain)
    actions = np.asarray(episode["actions"], dtype=np.float64)
    physics = env._env.physics
    if render:
        physics.render(height=render[0], width=render[1], camera_id="top")  # uploads meshes and textures
    start = time.perf_counter()
    for t in range(steps):
        if t > 0 and t % len(actions) == 0:
            sim.BOX_POSE[0] = np.asarray(episode["objects"], dtype=np.float64)
            env._env.reset()
        control_step(env, actions[t % len(actions)])
        if render:
            physics.render(height=render[0], width=render[1], camera_id="top")
    return steps / (time.perf_counter() - start)


def gym_step_rate(task, episode, steps):
    env = AlohaEnv(task, obs_type="pixels")
    sim.BOX_POSE[0] = np.asarray(episode["objects"], dtype=np.float64)
    env._env.reset()
    actions = np.asarray(episode["actions"], dtype=np.float64)
    env.step(actions[0])
    start = time.perf_counter()
    for t in range(steps):
        env.step(actions[(t + 1) % len(actions)])
    return steps / (time.perf_counter() - start)


def main():
    episodes = json.load(open(sys.argv[1]))
    physics_steps = int(sys.argv[3]) if len(sys.argv) > 3 else 4000
    render_steps = int(sys.argv[4]) if len(sys.argv) > 4 else 200
    rows = []
    for name, task in [("sim_transfer_cube", "transfer_cube"), ("sim_insertion", "insertion")]:
        ep = episodes[name]
        row = {
            "task": name,
            "physics_only_control_steps_per_s": measure(task, ep, physics_steps),
            "render_top_every_step_120x160_control_steps_per_s": measure(task, ep, render_steps, (120, 160)),
            "render_top_every_step_480x640_control_steps_per_s": measure(task, ep, render_steps, (480, 640)),
            "render_top_every_step_480x640_shadows_msaa4_control_steps_per_s":
                measure(task, ep, max(render_steps // 4, 10), (480, 640), plain=False),
            "gym_env_step_pixels_steps_per_s": gym_step_rate(task, ep, 10),
            "replay_max_reward": max_reward(task, ep),
        }
        print(name, {k: round(v, 1) for k, v in row.items() if k != "task"}, flush=True)
        rows.append(row)
    from importlib.metadata import version
    json.dump({"mujoco": version("mujoco"), "dm_control": version("dm_control"), "gym_aloha": version("gym-aloha"),
               "tasks": rows},
              open(sys.argv[2], "w"), indent=2)


if __name__ == "__main__":
    main()
