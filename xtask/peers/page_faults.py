"""Diagnostic: time and minor page faults of single PyTorch-peer repetitions
(the `act_bench.py` network), to see what glibc's allocator costs.

Usage (from the repository root, after `cargo xtask bench-peers`, which
creates the venv and results/bench/act.json):
    target/peers-venv/bin/python xtask/peers/page_faults.py PRESET infer1|infer8|train REPS
and the same with the malloc settings of host-harness:
    GLIBC_TUNABLES=glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold=1099511627776:glibc.malloc.arena_max=1 \\
    target/peers-venv/bin/python xtask/peers/page_faults.py ...
"""
import json
import os
import resource
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import act_bench  # noqa: E402


def main():
    preset, measure, reps = sys.argv[1], sys.argv[2], int(sys.argv[3])
    shapes = json.load(open("results/bench/act.json"))
    torch.set_num_threads(shapes["threads"])
    case = act_bench.Case(next(r for r in shapes["presets"] if r["preset"] == preset))
    case.run(measure)  # warm-up
    for _ in range(reps):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        ms = case.time_ms(measure)
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
        print(f"{preset} {measure}: {ms:.0f} ms, {faults} minor page faults", flush=True)


if __name__ == "__main__":
    main()
