"""The fixed input streams of host-harness/tests/python_fixtures.rs, in NumPy.

Every value is an integer divided by a power of two, so these are the same
float32 bits Rust builds.
"""

import struct

import numpy as np

import ksel


def encoder(n: int, length: int) -> np.ndarray:
    """ACT's encoder output of stream `n`."""
    i = np.arange(length, dtype=np.int64)
    return ((n * 7919 + i * 13) % 2001 - 1000).astype(np.float32) / np.float32(256)


def chunk(n: int, k: int) -> np.ndarray:
    """Chunk `n`: K rows of 14 joint targets."""
    t = np.arange(k, dtype=np.int64)[:, None]
    j = np.arange(ksel.ACTION_DIM, dtype=np.int64)[None, :]
    return ((n * 37 + t * 11 + j * 5) % 301 - 150).astype(np.float32) / np.float32(128)


def joints(step: int) -> np.ndarray:
    """The joints measured after step `step`."""
    j = np.arange(ksel.ACTION_DIM, dtype=np.int64)
    return ((step * 3 + j) % 41 - 20).astype(np.float32) / np.float32(64)


class Digest:
    """FNV-1a over the replies, as the Rust side computes it."""

    def __init__(self) -> None:
        self.value = 0xCBF29CE484222325

    def feed(self, data: bytes) -> None:
        for b in data:
            self.value ^= b
            self.value = (self.value * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF

    def decision(self, d: ksel.Decision) -> None:
        self.feed(b"D" + struct.pack("<HH", d.k, d.index))
        self.feed(d.logits.astype("<f4").tobytes())

    def step(self, s: ksel.Step) -> None:
        step = 0xFFFFFFFF if s.step is None else s.step
        index = 0xFFFF if s.index is None else s.index
        has_target = s.target is not None
        self.feed(b"S" + struct.pack("<IHBBB", step, index, s.need_chunk, s.starved, has_target))
        if has_target:
            self.feed(s.target.astype("<f4").tobytes())


def run_scenario(spec: dict, root) -> dict:
    """Runs one executor scenario of the fixture through `ksel.Executor`."""
    image = ksel.Image.load(root / spec["image"]) if spec["image"] else None
    ex = ksel.Executor(
        image,
        max_k=spec["max_k"],
        stale_threshold=spec["stale_threshold"],
        stale_min_steps=spec["stale_min_steps"],
        ensembled_fallback=spec["ensembled_fallback"],
        latency_steps=spec["latency_steps"],
    )
    k = ex.boot["chunk_len"]
    e = ex.boot["encoder_dim"]
    digest, ks, starved = Digest(), [], 0

    def give(n: int, first: bool) -> None:
        nonlocal starved
        feats = encoder(n, e) if image else None
        decision, step = ex.chunk(chunk(n, k), feats, first_of_episode=first)
        ks.append(decision.k)
        digest.decision(decision)
        if step is not None:
            digest.step(step)
            starved += step.starved

    give(0, True)
    n, pending = 1, None
    for t in range(250):
        step = ex.tick(joints(t) if spec["measured"] else None)
        digest.step(step)
        starved += step.starved
        if step.need_chunk:
            pending = t + max(spec["latency_steps"] - 1, 0)
        if pending is not None and t >= pending:
            give(n, False)
            n, pending = n + 1, None
    return {"ks": ks, "starved": starved, "digest": f"{digest.value:016x}"}
