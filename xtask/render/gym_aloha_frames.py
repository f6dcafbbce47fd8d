"""Reference frames from gym-aloha, for host-harness's as-shipped renderer
(`cargo xtask render-reference`; checked by host-harness/tests/render_reference.rs).

For each entry of POSES_JSON (task "transfer" or "insertion", the object
qpos, the number of control steps with the arms held at their start pose),
resets gym-aloha's environment with those object poses, steps, and writes the
480x640 `top` frame gym-aloha returns (shadows and 4x MSAA, as shipped) as
OUT_DIR/<name>.png, plus OUT_DIR/renderer.json naming the GL renderer.

Usage: MUJOCO_GL=egl python gym_aloha_frames.py POSES_JSON OUT_DIR
"""
import json
import os
import sys

import numpy as np
from gym_aloha.env import AlohaEnv
from gym_aloha.tasks import sim

# The arms' start pose (joints), as gym-aloha's constants give it.
ARM = [0.0, -0.96, 1.16, 0.0, -0.3, 0.0]


def write_png(path, rgb):
    """An 8-bit RGB PNG, with no ancillary chunks (zlib level 9)."""
    import struct
    import zlib

    height, width, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[row].tobytes() for row in range(height))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def gl_renderer(env):
    from OpenGL import GL

    env._env.physics.render(height=8, width=8, camera_id="top")  # makes the context current
    return {
        "vendor": GL.glGetString(GL.GL_VENDOR).decode(),
        "renderer": GL.glGetString(GL.GL_RENDERER).decode(),
        "version": GL.glGetString(GL.GL_VERSION).decode(),
    }


def main():
    poses_path, out_dir = sys.argv[1], sys.argv[2]
    os.makedirs(out_dir, exist_ok=True)
    entries = json.load(open(poses_path))["frames"]
    renderer = None
    for entry in entries:
        env = AlohaEnv({"transfer": "transfer_cube", "insertion": "insertion"}[entry["task"]], obs_type="pixels")
        # The inner dm_control environment: AlohaEnv.reset would draw its own
        # object poses, the task's initialize_episode takes BOX_POSE.
        sim.BOX_POSE[0] = np.asarray(entry["objects"], dtype=np.float64)
        step = env._env.reset()
        action = np.asarray(ARM + [entry["gripper"]] + ARM + [entry["gripper"]], dtype=np.float64)
        for _ in range(entry["steps"]):
            step = env._env.step(action)
        frame = step.observation["images"]["top"]
        assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8, frame.shape
        write_png(os.path.join(out_dir, entry["name"] + ".png"), np.ascontiguousarray(frame))
        if renderer is None:
            renderer = gl_renderer(env)
        print(entry["name"], "written")
    with open(os.path.join(out_dir, "renderer.json"), "w") as f:
        json.dump(renderer, f, indent=2, sort_keys=True)
        f.write("\n")


if __name__ == "__main__":
    main()
