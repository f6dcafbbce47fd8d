"""A tiny LeRobot v3 dataset made with LeRobot's own API, for
`host-harness import-dataset`'s tests: 2 episodes of 20 frames, 14-dim
state and action, one 48x64 camera `observation.images.top` stored as
video. Imported by make_fixtures.py (`--dataset`)."""

import shutil
from pathlib import Path

import torch
from safetensors.torch import save_file

from lerobot.datasets.lerobot_dataset import LeRobotDataset

EPISODES, FRAMES, H, W, FPS = 2, 20, 48, 64, 50
NAMES = [f"joint_{i}" for i in range(14)]


def frame_image(episode: int, t: int) -> torch.Tensor:
    """A smooth, moving picture (codecs keep such content well): [H, W, 3] uint8."""
    ys = torch.arange(H).view(H, 1, 1).float()
    xs = torch.arange(W).view(1, W, 1).float()
    c = torch.tensor([0.0, 1.0, 2.0]).view(1, 1, 3)
    img = 128 + 90 * torch.sin(xs / 9.0 + t / 5.0 + c + episode) * torch.cos(ys / 11.0 - c / 2)
    y0, x0 = 8 + t, 10 + 2 * t
    img[y0:y0 + 12, x0:x0 + 12, :] = 250.0 if episode == 0 else 20.0
    return img.clamp(0, 255).round().to(torch.uint8)


def make(out: Path, work: Path) -> dict:
    root = out / "dataset"
    shutil.rmtree(root, ignore_errors=True)
    features = {
        "observation.state": {"dtype": "float32", "shape": (14,), "names": NAMES},
        "action": {"dtype": "float32", "shape": (14,), "names": NAMES},
        "observation.images.top": {"dtype": "video", "shape": (H, W, 3), "names": ["height", "width", "channels"]},
    }
    ds = LeRobotDataset.create(repo_id="fixture/aloha_tiny", fps=FPS, features=features, root=root,
                               robot_type="aloha", use_videos=True)
    gen = torch.Generator().manual_seed(7)
    states, actions, images = [], [], []
    for e in range(EPISODES):
        for t in range(FRAMES):
            state = torch.randn(14, generator=gen) * 0.5 + 0.01 * t
            action = torch.randn(14, generator=gen) * 0.5
            img = frame_image(e, t)
            ds.add_frame({"observation.state": state.numpy(), "action": action.numpy(),
                          "observation.images.top": img.numpy(), "task": "transfer the cube"})
            states.append(state)
            actions.append(action)
            images.append(img)
        ds.save_episode()
    ds.finalize()
    # Only what a download holds: no local caches.
    for cache in root.rglob("images"):
        if cache.is_dir():
            shutil.rmtree(cache)
    save_file({"state": torch.stack(states), "action": torch.stack(actions), "top": torch.stack(images)},
              str(out / "dataset_expected.safetensors"))
    return {
        "episodes": EPISODES,
        "frames_per_episode": FRAMES,
        "image": [H, W, 3],
        "fps": FPS,
        "bytes": sum(f.stat().st_size for f in root.rglob("*") if f.is_file()),
        "files": sorted(str(f.relative_to(root)) for f in root.rglob("*") if f.is_file()),
    }
