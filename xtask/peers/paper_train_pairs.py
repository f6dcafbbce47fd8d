"""Diagnostic: the paper-size ACT training step, tch against PyTorch eager,
alternating single steps (A B, B A, ...) with 300 ms between them, as
`cargo xtask bench-peers` does, but with only the paper preset built on
either side and as many pairs as asked.

Usage (from the repository root, after `cargo build --release -p
host-harness` and `cargo xtask bench-peers`, which creates the venv):
    target/peers-venv/bin/python xtask/peers/paper_train_pairs.py PAIRS
"""
import statistics
import subprocess
import sys
import tempfile
import time


def main():
    pairs = int(sys.argv[1])
    rust = subprocess.Popen(["target/release/host-harness", "bench", "act", "--presets", "paper", "--serve"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    shapes = tempfile.NamedTemporaryFile("w", suffix=".json", delete=False)
    shapes.write(rust.stdout.readline())
    shapes.close()
    peer = subprocess.Popen([sys.executable, "xtask/peers/act_bench.py", "--serve", shapes.name],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    print(peer.stdout.readline().strip(), flush=True)

    def step_ms(side):
        side.stdin.write("paper train\n")
        side.stdin.flush()
        ms = float(side.stdout.readline())
        time.sleep(0.3)
        return ms

    step_ms(rust)  # warm-up
    step_ms(peer)
    tch, torch = [], []
    for i in range(pairs):
        if i % 2 == 0:
            tch.append(step_ms(rust))
            torch.append(step_ms(peer))
        else:
            torch.append(step_ms(peer))
            tch.append(step_ms(rust))
        print(f"pair {i}: tch {tch[-1]:.0f} ms, PyTorch {torch[-1]:.0f} ms, ratio {tch[-1] / torch[-1]:.2f}", flush=True)
    a, b = statistics.median(tch), statistics.median(torch)
    below = sum(x < y for x, y in zip(tch, torch))
    print(f"medians: tch {a:.0f} ms, PyTorch {b:.0f} ms, ratio {a / b:.3f}; pairs below 1: {below}/{pairs}")
    for side in (rust, peer):
        side.stdin.write("quit\n")
        side.stdin.flush()
        side.wait()


if __name__ == "__main__":
    main()
