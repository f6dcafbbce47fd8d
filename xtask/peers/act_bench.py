"""ACT in PyTorch eager, with the shapes of host-harness's ACT, for latency
comparison only (`cargo xtask bench-peers`).

Reads the presets' architectures from host-harness's `results/bench/act.json`
(written by `host-harness bench act`), builds the same network (the script
fails when its parameter count differs from the Rust model's), and times
inference at batch 1 and 8 and one AdamW training step, like the Rust bench:
one warm-up, then the median of `reps` repetitions (`train_reps` for training).

Usage: python act_bench.py RUST_JSON OUT_JSON
   or: python act_bench.py --serve RUST_SHAPES_JSON   (one repetition per
       `PRESET infer1|infer8|train` line on stdin, as `host-harness bench
       act --serve`; `cargo xtask bench-peers` alternates the two)
"""
import json
import math
import sys
import time

import torch
from torch import nn
import torch.nn.functional as F

IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)
STATE_DIM = 14
ACTION_DIM = 14


class Attention(nn.Module):
    def __init__(self, d, heads, dropout):
        super().__init__()
        self.q, self.k, self.v, self.out = (nn.Linear(d, d) for _ in range(4))
        self.heads, self.dropout = heads, dropout

    def forward(self, query, key, value, key_padding=None):
        b, lq, d = query.shape
        lk = key.shape[1]
        h = self.heads
        split = lambda x, l: x.view(b, l, h, d // h).transpose(1, 2)  # [B, H, l, d/H]
        q, k, v = split(self.q(query), lq), split(self.k(key), lk), split(self.v(value), lk)
        scores = q @ k.transpose(-2, -1) / math.sqrt(d // h)  # [B, H, Lq, Lk]
        if key_padding is not None:
            scores = scores.masked_fill(key_padding.view(b, 1, 1, lk), float("-inf"))
        weights = F.dropout(scores.softmax(-1), self.dropout, self.training)
        return self.out((weights @ v).transpose(1, 2).reshape(b, lq, d))


class FeedForward(nn.Module):
    def __init__(self, d, hidden, dropout):
        super().__init__()
        self.fc1, self.fc2, self.dropout = nn.Linear(d, hidden), nn.Linear(hidden, d), dropout

    def forward(self, x):
        return self.fc2(F.dropout(self.fc1(x).relu(), self.dropout, self.training))


class EncoderLayer(nn.Module):
    """Post-norm, position embeddings added to queries and keys."""

    def __init__(self, c):
        super().__init__()
        d = c["d_model"]
        self.attn = Attention(d, c["n_heads"], c["dropout"])
        self.ff = FeedForward(d, c["dim_feedforward"], c["dropout"])
        self.norm1, self.norm2, self.p = nn.LayerNorm(d), nn.LayerNorm(d), c["dropout"]

    def forward(self, x, pos, key_padding=None):
        qk = x + pos
        x = self.norm1(x + F.dropout(self.attn(qk, qk, x, key_padding), self.p, self.training))
        return self.norm2(x + F.dropout(self.ff(x), self.p, self.training))


class DecoderLayer(nn.Module):
    def __init__(self, c):
        super().__init__()
        d = c["d_model"]
        self.self_attn = Attention(d, c["n_heads"], c["dropout"])
        self.cross_attn = Attention(d, c["n_heads"], c["dropout"])
        self.ff = FeedForward(d, c["dim_feedforward"], c["dropout"])
        self.norms = nn.ModuleList(nn.LayerNorm(d) for _ in range(3))
        self.p = c["dropout"]

    def forward(self, tgt, query_pos, memory, memory_pos):
        q = tgt + query_pos
        tgt = self.norms[0](tgt + F.dropout(self.self_attn(q, q, tgt), self.p, self.training))
        crossed = self.cross_attn(tgt + query_pos, memory + memory_pos, memory)
        tgt = self.norms[1](tgt + F.dropout(crossed, self.p, self.training))
        return self.norms[2](tgt + F.dropout(self.ff(tgt), self.p, self.training))


class BasicBlock(nn.Module):
    def __init__(self, c_in, c_out, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.down = None
        if stride != 1 or c_in != c_out:
            self.down = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x):
        y = self.bn2(self.conv2(self.bn1(self.conv1(x)).relu()))
        return (y + (x if self.down is None else self.down(x))).relu()


class Resnet18(nn.Module):
    channels = 512

    def __init__(self, c_in):
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(c_in, 64, 7, 2, 3, bias=False), nn.BatchNorm2d(64), nn.ReLU(),
                                  nn.MaxPool2d(3, 2, 1))
        blocks, c_in = [], 64
        for i, c_out in enumerate([64, 128, 256, 512]):
            blocks += [BasicBlock(c_in, c_out, 1 if i == 0 else 2), BasicBlock(c_out, c_out, 1)]
            c_in = c_out
        self.blocks = nn.Sequential(*blocks)

    def forward(self, x):
        return self.blocks(self.stem(x))


class SmallCnn(nn.Module):
    """Per stage: stride-2 conv + GroupNorm + ReLU, then x + ReLU(GN(conv(x)))."""

    def __init__(self, channels, c_in):
        super().__init__()
        self.channels = channels[-1]
        self.stages = nn.ModuleList()
        for c in channels:
            groups = 8 if c % 8 == 0 else 1
            self.stages.append(nn.ModuleList([nn.Conv2d(c_in, c, 3, 2, 1), nn.GroupNorm(groups, c),
                                              nn.Conv2d(c, c, 3, 1, 1), nn.GroupNorm(groups, c)]))
            c_in = c

    def forward(self, x):
        for down, norm_down, res, norm_res in self.stages:
            x = norm_down(down(x)).relu()
            x = x + norm_res(res(x)).relu()
        return x


def sine_2d(h, w, d):
    """DETR's normalised 2-D sine embedding: [h*w, d]."""
    half = d // 2
    ys = (torch.arange(h, dtype=torch.float64) + 1) / (h + 1e-6) * 2 * math.pi
    xs = (torch.arange(w, dtype=torch.float64) + 1) / (w + 1e-6) * 2 * math.pi
    i = torch.arange(half)
    freq = 10000.0 ** ((2 * (i // 2)).double() / half)
    def enc(v):
        a = v[:, None] / freq
        return torch.where(i % 2 == 0, a.sin(), a.cos())
    ey, ex = enc(ys), enc(xs)  # [h, half], [w, half]
    return torch.cat([ey[:, None, :].expand(h, w, half), ex[None, :, :].expand(h, w, half)], -1).reshape(h * w, d).float()


def sine_1d(n, d):
    pos = torch.arange(n, dtype=torch.float64)[:, None]
    i = torch.arange(d)
    a = pos / 10000.0 ** ((2 * (i // 2)).double() / d)
    return torch.where(i % 2 == 0, a.sin(), a.cos()).float()


class Act(nn.Module):
    def __init__(self, c):
        super().__init__()
        d, k, l = c["d_model"], c["chunk_size"], c["latent_dim"]
        self.c = c
        c_in = 5 if c.get("coord_channels") else 3  # RGB, plus x and y (CoordConv)
        self.backbone = Resnet18(c_in) if c["backbone"] == "resnet18" else SmallCnn(c["cnn_channels"], c_in)
        self.input_proj = nn.Conv2d(self.backbone.channels, d, 1)
        self.latent_proj = nn.Linear(l, d)
        self.state_proj = nn.Linear(STATE_DIM, d)
        self.token_pos = nn.Parameter(torch.randn(2, d) * 0.02)
        self.encoder = nn.ModuleList(EncoderLayer(c) for _ in range(c["n_encoder_layers"]))
        self.queries = nn.Parameter(torch.randn(k, d))
        self.decoder = nn.ModuleList(DecoderLayer(c) for _ in range(c["n_decoder_layers"]))
        self.decoder_norm = nn.LayerNorm(d)
        self.action_head = nn.Linear(d, ACTION_DIM)
        # CVAE encoder (training only).
        self.cls = nn.Parameter(torch.randn(1, d) * 0.02)
        self.vae_state_proj = nn.Linear(STATE_DIM, d)
        self.vae_action_proj = nn.Linear(ACTION_DIM, d)
        self.vae_layers = nn.ModuleList(EncoderLayer(c) for _ in range(c["n_vae_encoder_layers"]))
        self.latent_out = nn.Linear(d, 2 * l)
        self.register_buffer("vae_pos", sine_1d(k + 2, d))
        self.register_buffer("mean", torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGE_STD).view(1, 3, 1, 1))
        self.image_pos = None

    def encode(self, qpos, images, z):
        x = (images.permute(0, 3, 1, 2).float() / 255.0 - self.mean) / self.std  # [B, 3, H, W]
        if self.c.get("coord_channels"):
            b, _, h, w = x.shape
            ys = torch.linspace(-1, 1, h).view(1, 1, h, 1).expand(b, 1, h, w)
            xs = torch.linspace(-1, 1, w).view(1, 1, 1, w).expand(b, 1, h, w)
            x = torch.cat([x, xs, ys], 1)  # [B, 5, H, W]
        f = self.input_proj(self.backbone(x))  # [B, d, h, w]
        if self.image_pos is None:
            self.image_pos = sine_2d(f.shape[2], f.shape[3], self.c["d_model"])
        tokens = f.flatten(2).transpose(1, 2)  # [B, N, d]
        x = torch.cat([self.latent_proj(z)[:, None], self.state_proj(qpos)[:, None], tokens], 1)  # [B, 2+N, d]
        pos = torch.cat([self.token_pos, self.image_pos], 0)
        for layer in self.encoder:
            x = layer(x, pos)
        return x, pos

    def decode(self, memory, pos):
        tgt = torch.zeros(memory.shape[0], self.c["chunk_size"], self.c["d_model"])
        for layer in self.decoder:
            tgt = layer(tgt, self.queries, memory, pos)
        return self.action_head(self.decoder_norm(tgt))  # [B, K, 14]

    def forward_train(self, qpos, images, actions, is_pad, noise):
        b = qpos.shape[0]
        cls = self.cls[None].expand(b, 1, -1)  # [B, 1, d]
        x = torch.cat([cls, self.vae_state_proj(qpos)[:, None], self.vae_action_proj(actions)], 1)  # [B, K+2, d]
        mask = torch.cat([torch.zeros(b, 2, dtype=torch.bool), is_pad], 1)
        for layer in self.vae_layers:
            x = layer(x, self.vae_pos, mask)
        stats = self.latent_out(x[:, 0])
        mu, logvar = stats.chunk(2, -1)
        z = mu + (logvar / 2).exp() * noise
        memory, pos = self.encode(qpos, images, z)
        return self.decode(memory, pos), mu, logvar

    def infer(self, qpos, images):
        z = torch.zeros(qpos.shape[0], self.c["latent_dim"])
        memory, pos = self.encode(qpos, images, z)
        return self.decode(memory, pos), memory


class Case:
    """One preset's network, inputs and optimiser, ready to time."""

    def __init__(self, r):
        c = r["model"]
        torch.manual_seed(0)
        self.model = model = Act(c)
        self.parameters = sum(p.numel() for p in model.parameters())
        if self.parameters != r["parameters"]:
            sys.exit(f"{r['preset']}: the PyTorch model has {self.parameters} parameters, the Rust one "
                     f"{r['parameters']}: the shapes differ")
        h, w = c["image_height"], c["image_width"]
        inputs = lambda b: (torch.randn(b, STATE_DIM), torch.randint(0, 256, (b, h, w, 3), dtype=torch.uint8))
        self.single, self.eight = inputs(1), inputs(8)
        self.bsz, k = r["train_batch_size"], c["chunk_size"]
        qb, ib = inputs(self.bsz)
        actions, is_pad = torch.randn(self.bsz, k, ACTION_DIM), torch.zeros(self.bsz, k, dtype=torch.bool)
        noise = torch.randn(self.bsz, c["latent_dim"])
        opt = torch.optim.AdamW(model.parameters(), lr=r["lr"], weight_decay=r["weight_decay"])

        def step():
            pred, mu, logvar = model.forward_train(qb, ib, actions, is_pad, noise)
            valid = (~is_pad).float()[..., None]
            l1 = ((pred - actions).abs() * valid).sum() / (valid.sum() * ACTION_DIM).clamp_min(1.0)
            kl = (-0.5 * (1 + logvar - mu.square() - logvar.exp())).sum(1).mean()
            loss = l1 + c["kl_weight"] * kl
            opt.zero_grad()
            loss.backward()
            opt.step()

        self.step = step

    def run(self, measure):
        """One repetition of infer1, infer8 or train."""
        if measure == "train":
            self.model.train()
            self.step()
            return
        qpos, images = {"infer1": self.single, "infer8": self.eight}[measure]
        self.model.eval()
        with torch.no_grad():
            self.model.infer(qpos, images)

    def time_ms(self, measure):
        start = time.perf_counter()
        self.run(measure)
        return (time.perf_counter() - start) * 1e3

    def median_ms(self, measure, reps):
        """The median of `reps` timed repetitions after one warm-up, as the Rust bench."""
        self.run(measure)
        times = sorted(self.time_ms(measure) for _ in range(reps))
        n = len(times)
        return times[n // 2] if n % 2 == 1 else (times[n // 2 - 1] + times[n // 2]) / 2


def serve(rust):
    """Answers `PRESET MEASURE` lines on stdin with one repetition's
    milliseconds (after printing `ready TORCH_VERSION THREADS`), until `quit`."""
    cases = {r["preset"]: Case(r) for r in rust["presets"]}
    print(f"ready {torch.__version__} {torch.get_num_threads()}", flush=True)
    for line in sys.stdin:
        words = line.split()
        if not words:
            continue
        if words == ["quit"]:
            break
        if len(words) != 2 or words[0] not in cases or words[1] not in ("infer1", "infer8", "train"):
            sys.exit(f"cannot read command {line!r}: use PRESET infer1|infer8|train, or quit")
        print(f"{cases[words[0]].time_ms(words[1]):.6f}", flush=True)


def main():
    if sys.argv[1] == "--serve":
        rust = json.load(open(sys.argv[2]))
        torch.set_num_threads(rust["threads"])
        serve(rust)
        return
    rust_path, out_path = sys.argv[1], sys.argv[2]
    rust = json.load(open(rust_path))
    torch.set_num_threads(rust["threads"])
    rows = []
    for r in rust["presets"]:
        case = Case(r)
        infer1 = case.median_ms("infer1", rust["reps"])
        infer8 = case.median_ms("infer8", rust["reps"])
        train = case.median_ms("train", r["train_reps"])
        print(f"{r['preset']}: PyTorch eager inference {infer1:.1f} ms (batch 1), {infer8:.1f} ms (batch 8); "
              f"training step {train:.0f} ms (batch {case.bsz})", flush=True)
        rows.append({"preset": r["preset"], "parameters": case.parameters, "inference_batch1_ms": infer1,
                     "inference_batch8_ms": infer8, "train_step_ms": train, "train_batch_size": case.bsz})
    json.dump({"torch": torch.__version__, "threads": torch.get_num_threads(), "presets": rows},
              open(out_path, "w"), indent=2)


if __name__ == "__main__":
    main()
