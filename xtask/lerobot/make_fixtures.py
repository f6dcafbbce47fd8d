"""Writes the LeRobot fixtures that host-harness's interop tests read.

Run by `cargo xtask lerobot-fixtures` inside a throwaway venv holding
lerobot 0.6.1. Writes, under OUT:

* `policy/`: a random-weight LeRobot ACT with the ALOHA features (14-dim
  state and action, one 480x640 camera `observation.images.top`), as
  `save_pretrained` writes it (config, processors with their statistics),
  its `model.safetensors` stored as f16. Every weight and buffer is rounded
  to f16 before the outputs are recorded, so the f16 file holds the very
  network LeRobot ran.
* `expected.safetensors`: 3 observations and LeRobot's outputs on them:
  the normalised chunk, the de-normalised chunk, and `select_action` (raw
  and de-normalised) over 3 steps.
* `fixture.json`: versions, the configuration and the file sizes.

With `--roundtrip HOST_HARNESS`, it also imports the f32 policy with
`host-harness import-lerobot`, exports it back with `export-lerobot`, loads
the export in LeRobot and records the largest difference of its outputs
from the original's in `roundtrip.json`.

With `--dataset`, it writes `dataset/`: a tiny LeRobot v3 dataset (2
episodes of 20 frames, 48x64 images) made with LeRobot's own API, and
`dataset_expected.safetensors` with the values written.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

import lerobot
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.factory import make_pre_post_processors

STATE = "observation.state"
TOP = "observation.images.top"
ACTION = "action"
H, W = 480, 640
STEPS = 3
POS_TABLE = "vae_encoder_pos_enc"


def config() -> ACTConfig:
    # A narrow transformer keeps the fixture small; the backbone is LeRobot's
    # own ResNet18. Two decoder layers check that every layer is used.
    return ACTConfig(
        input_features={
            STATE: PolicyFeature(type=FeatureType.STATE, shape=(14,)),
            TOP: PolicyFeature(type=FeatureType.VISUAL, shape=(3, H, W)),
        },
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(14,))},
        normalization_mapping={
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MIN_MAX,
        },
        device="cpu",
        push_to_hub=False,
        pretrained_backbone_weights=None,
        chunk_size=100,
        n_action_steps=100,
        dim_model=64,
        n_heads=4,
        dim_feedforward=128,
        n_encoder_layers=2,
        n_decoder_layers=2,
        n_vae_encoder_layers=1,
        latent_dim=32,
    )


def randomize(policy: ACTPolicy, gen: torch.Generator) -> None:
    """Frozen batch norm starts as the identity, which would test nothing:
    give its statistics and affine terms random values. Then round every
    tensor to f16, but for the fixed sinusoid table of the CVAE encoder,
    which the importer checks against its own."""
    with torch.no_grad():
        for name, t in policy.state_dict().items():
            if name.endswith(POS_TABLE):
                continue
            if ".bn" in name or "downsample.1" in name:
                if name.endswith("running_mean") or name.endswith("bias"):
                    t.copy_(torch.randn(t.shape, generator=gen) * 0.1)
                elif name.endswith("running_var") or name.endswith("weight"):
                    t.copy_(torch.rand(t.shape, generator=gen) + 0.5)
            if t.is_floating_point():
                t.copy_(t.half().float())


def stats(gen: torch.Generator) -> dict:
    def r(*shape, scale=1.0):
        return torch.randn(*shape, generator=gen) * scale

    state_mean = r(14, scale=0.3)
    action_min = r(14, scale=0.2) - 1.0
    return {
        STATE: {"mean": state_mean, "std": torch.rand(14, generator=gen) * 0.5 + 0.1,
                "min": state_mean - 1.0, "max": state_mean + 1.0},
        ACTION: {"mean": r(14, scale=0.3), "std": torch.rand(14, generator=gen) + 0.1,
                 "min": action_min, "max": action_min + torch.rand(14, generator=gen) * 2 + 0.5},
        # Not ImageNet's, so that a test notices statistics ignored.
        TOP: {"mean": torch.tensor([0.42, 0.51, 0.33]).view(3, 1, 1),
              "std": torch.tensor([0.19, 0.27, 0.24]).view(3, 1, 1),
              "min": torch.zeros(3, 1, 1), "max": torch.ones(3, 1, 1)},
    }


def observations(gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """3 states [3, 14] and 3 top frames [3, H, W, 3] uint8: smooth gradients
    and a bright square (so that they compress), plus a little noise."""
    ys = torch.arange(H).view(H, 1, 1).float()
    xs = torch.arange(W).view(1, W, 1).float()
    frames = []
    for i in range(STEPS):
        c = torch.tensor([1.0, 2.0, 3.0]).view(1, 1, 3)
        img = (ys * (0.3 + 0.1 * i) + xs * 0.2 * c + 40 * i) % 256
        y0, x0 = 100 + 60 * i, 150 + 90 * i
        img[y0:y0 + 80, x0:x0 + 80, :] = 230.0
        img = img + torch.randint(0, 8, img.shape, generator=gen).float()
        frames.append(img.clamp(0, 255).to(torch.uint8))
    states = torch.randn(STEPS, 14, generator=gen) * 0.4
    return states, torch.stack(frames)


def batch(state: torch.Tensor, frame: torch.Tensor) -> dict:
    # As lerobot's env wrapper hands them over: float CHW in [0, 1].
    return {STATE: state.view(1, 14), TOP: frame.permute(2, 0, 1).float().div(255).unsqueeze(0)}


def outputs(policy: ACTPolicy, pre, post, states, frames) -> dict:
    out = {}
    with torch.no_grad():
        norm, denorm = [], []
        for i in range(STEPS):
            chunk = policy.predict_action_chunk(pre(batch(states[i], frames[i])))  # [1, K, 14]
            norm.append(chunk[0])
            denorm.append(post(chunk)[0])
        out["chunk_normalized"] = torch.stack(norm)  # [3, K, 14]
        out["chunk"] = torch.stack(denorm)  # [3, K, 14]
        policy.reset()
        raw, actions = [], []
        for i in range(STEPS):
            a = policy.select_action(pre(batch(states[i], frames[i])))  # [1, 14]
            raw.append(a[0])
            actions.append(post(a)[0])
        out["select_action_normalized"] = torch.stack(raw)  # [3, 14]
        out["select_action"] = torch.stack(actions)  # [3, 14]
    return out


def load(directory: Path):
    policy = ACTPolicy.from_pretrained(str(directory))
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(directory))
    return policy, pre, post


def size_of(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else path.stat().st_size


def make_policy(out: Path, work: Path) -> dict:
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(1234)
    cfg = config()
    policy = ACTPolicy(cfg)
    randomize(policy, gen)
    policy.eval()
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats(gen))
    f32_dir = work / "policy_f32"
    shutil.rmtree(f32_dir, ignore_errors=True)
    policy.save_pretrained(f32_dir)
    pre.save_pretrained(f32_dir)
    post.save_pretrained(f32_dir)

    # What LeRobot computes on the saved directory, loaded back as a user would.
    policy, pre, post = load(f32_dir)
    states, frames = observations(gen)
    expected = outputs(policy, pre, post, states, frames)
    expected["observation_state"] = states
    expected["observation_top"] = frames
    save_file({k: v.contiguous() for k, v in expected.items()}, str(out / "expected.safetensors"))

    committed = out / "policy"
    shutil.rmtree(committed, ignore_errors=True)
    shutil.copytree(f32_dir, committed)
    weights = load_file(str(f32_dir / "model.safetensors"))
    save_file({k: (v.half() if v.is_floating_point() and not k.endswith(POS_TABLE) else v)
               for k, v in weights.items()},
              str(committed / "model.safetensors"))
    return {
        "policy_bytes": size_of(committed),
        "expected_bytes": size_of(out / "expected.safetensors"),
        "parameters": sum(p.numel() for p in policy.parameters()),
        "files": sorted(p.name for p in committed.iterdir()),
    }


def roundtrip(out: Path, work: Path, host_harness: str) -> dict:
    f32_dir = work / "policy_f32"
    ours, back = work / "imported", work / "exported"
    for d in (ours, back):
        shutil.rmtree(d, ignore_errors=True)
    env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    subprocess.run([host_harness, "import-lerobot", "--policy", str(f32_dir), "--out", str(ours)], check=True, env=env)
    subprocess.run([host_harness, "export-lerobot", "--act", str(ours), "--out", str(back)], check=True, env=env)
    expected = load_file(str(out / "expected.safetensors"))
    policy, pre, post = load(back)
    got = outputs(policy, pre, post, expected["observation_state"], expected["observation_top"])
    diffs = {k: float((got[k] - expected[k]).abs().max()) for k in got}
    original = load_file(str(f32_dir / "model.safetensors"))
    exported = load_file(str(back / "model.safetensors"))
    weight_diff = max(float((original[k] - exported[k]).abs().max()) for k in original)
    result = {
        "what": "import-lerobot then export-lerobot of the fixture policy (f32), loaded back by "
                "ACTPolicy.from_pretrained and make_pre_post_processors(pretrained_path=...)",
        "loaded_by_lerobot": True,
        "same_tensor_names": sorted(original) == sorted(exported),
        "max_abs_weight_difference": weight_diff,
        "max_abs_output_difference": diffs,
        "passed": sorted(original) == sorted(exported) and max(diffs.values()) == 0.0,
    }
    result["own_checkpoint"] = own_checkpoint(out, work, host_harness, env)
    result["passed"] = result["passed"] and result["own_checkpoint"]["passed"]
    (out / "roundtrip.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return result


def own_checkpoint(out: Path, work: Path, host_harness: str, env: dict) -> dict:
    """A checkpoint this project trained (ResNet18, 5 steps on the imported
    fixture dataset), exported: LeRobot loads every tensor of it."""
    own = work / "own"
    shutil.rmtree(own, ignore_errors=True)
    own.mkdir(parents=True)
    preset = own / "resnet_smoke.toml"
    preset.write_text(
        'description = "ResNet18 smoke for the export check"\n[model]\nchunk_size = 100\nd_model = 32\nn_heads = 4\n'
        'dim_feedforward = 64\nn_encoder_layers = 1\nn_decoder_layers = 1\nn_vae_encoder_layers = 1\nlatent_dim = 32\n'
        'dropout = 0.1\nbackbone = "resnet18"\nimage_height = 48\nimage_width = 64\nkl_weight = 10.0\n'
        '[train]\nbatch_size = 8\nlr = 1e-3\nlr_backbone = 1e-3\nweight_decay = 1e-4\nepochs = 1\nmax_steps = 5\n'
        'validate_every = 5\ncheckpoint_every = 5\nval_batches = 1\nval_fraction = 0.2\nseed = 0\n')
    run = lambda *a: subprocess.run([host_harness, *a], check=True, env=env, stdout=subprocess.DEVNULL)
    run("import-dataset", "--lerobot", str(out / "dataset"), "--out", str(own / "data"))
    run("train-act", "--task", "sim_transfer_cube_human", "--preset", str(preset), "--data", str(own / "data"),
        "--out", str(own / "act"))
    run("export-lerobot", "--act", str(own / "act" / "last"), "--out", str(own / "lerobot"))
    policy, pre, post = load(own / "lerobot")
    stored = load_file(str(own / "lerobot" / "model.safetensors"))
    state = policy.state_dict()
    gen = torch.Generator().manual_seed(5)
    with torch.no_grad():
        chunk = post(policy.predict_action_chunk(pre({STATE: torch.randn(1, 14, generator=gen),
                                                       "observation.images.top": torch.rand(1, 3, 48, 64, generator=gen)})))
    same = sorted(stored) == sorted(state) and all(torch.equal(stored[k], state[k]) for k in state)
    return {
        "what": "import-dataset, train-act (ResNet18, 5 steps), export-lerobot; ACTPolicy.from_pretrained",
        "every_tensor_loaded": same,
        "chunk_shape": list(chunk.shape),
        "chunk_finite": bool(torch.isfinite(chunk).all()),
        "passed": same and bool(torch.isfinite(chunk).all()),
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--work", required=True, help="scratch folder (not committed)")
    ap.add_argument("--roundtrip", metavar="HOST_HARNESS")
    ap.add_argument("--dataset", action="store_true")
    args = ap.parse_args()
    out, work = Path(args.out), Path(args.work)
    out.mkdir(parents=True, exist_ok=True)
    work.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    info = {
        "generator": "xtask/lerobot/make_fixtures.py (cargo xtask lerobot-fixtures)",
        "lerobot": lerobot.__version__ if hasattr(lerobot, "__version__") else "0.6.1",
        "torch": torch.__version__,
        "python": sys.version.split()[0],
        "threads": torch.get_num_threads(),
        "policy": make_policy(out, work),
    }
    if args.dataset:
        sys.path.insert(0, str(Path(__file__).parent))
        import make_dataset_fixture

        info["dataset"] = make_dataset_fixture.make(out, work)
    (out / "fixture.json").write_text(json.dumps(info, indent=2) + "\n")
    print(json.dumps(info, indent=2))
    if args.roundtrip:
        if not roundtrip(out, work, args.roundtrip)["passed"]:
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
