"""ACT's inference in ONNX Runtime and OpenVINO, for `cargo xtask bench-runtimes`.

    act_runtimes.py --serve DIR --presets cpu[,smoke] --threads N --image-sizes JSON
    act_runtimes.py --check DIR --presets cpu,smoke --image-sizes JSON --tolerance 5e-5

DIR holds what `host-harness bench act --serve` wrote on `PRESET export DIR`:
PRESET.b{1,8}.onnx (the network and weights libtorch times) with its inputs
and libtorch's outputs. Each runtime loads each graph once (ONNX Runtime
with every graph optimisation; OpenVINO's CPU plugin with the f32 precision
hint and the latency hint), runs it on the same inputs, and compares its
outputs with libtorch's. It then prints one JSON line (versions and the
largest differences) and answers stdin lines `RUNTIME PRESET infer1|infer8`
(RUNTIME: ort, openvino) with one repetition's milliseconds, until `quit`.
With --check it prints the differences and exits, non-zero when one is
above the tolerance (`cargo xtask test` runs it).
"""

import argparse
import json
import sys
import time

import numpy as np
import onnxruntime as ort
import openvino as ov

BATCHES = (1, 8)
MEASURES = {"infer1": 1, "infer8": 8}


def load_inputs(stem, batch, height_width):
    qpos = np.fromfile(stem + ".qpos.f32", dtype=np.float32).reshape(batch, 14)
    h, w = height_width
    images = np.fromfile(stem + ".images.u8", dtype=np.uint8).reshape(batch, h, w, 3)
    return {"qpos": qpos, "images": images}


def onnxruntime_runner(path, threads):
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    session = ort.InferenceSession(path, options, providers=["CPUExecutionProvider"])

    def run(feeds):
        actions, memory = session.run(["actions", "memory"], feeds)
        return actions, memory

    return run


def openvino_runner(core, path, threads):
    config = {"INFERENCE_PRECISION_HINT": "f32", "INFERENCE_NUM_THREADS": threads, "PERFORMANCE_HINT": "LATENCY"}
    compiled = core.compile_model(path, "CPU", config)
    request = compiled.create_infer_request()
    outputs = (compiled.output("actions"), compiled.output("memory"))

    def run(feeds):
        result = request.infer(feeds)
        return result[outputs[0]], result[outputs[1]]

    return run


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--serve", help="the folder bench act --serve exported to: time on command")
    mode.add_argument("--check", help="the folder bench act --serve exported to: check and exit")
    parser.add_argument("--tolerance", type=float, default=5e-5, help="--check: largest |difference| allowed")
    parser.add_argument("--presets", required=True, help="comma-separated preset names")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--image-sizes", required=True, help="JSON {preset: [H, W]}")
    args = parser.parse_args()
    sizes = json.loads(args.image_sizes)
    core = ov.Core()
    runners = {}
    inputs = {}
    checks = []
    folder = args.serve or args.check
    for preset in args.presets.split(","):
        for batch in BATCHES:
            stem = f"{folder}/{preset}.b{batch}"
            feeds = load_inputs(stem, batch, sizes[preset])
            inputs[(preset, batch)] = feeds
            for name, make in (
                ("ort", lambda p: onnxruntime_runner(p, args.threads)),
                ("openvino", lambda p: openvino_runner(core, p, args.threads)),
            ):
                run = make(stem + ".onnx")
                runners[(name, preset, batch)] = run
                actions, memory = run(feeds)
                want_actions = np.fromfile(stem + ".actions.f32", dtype=np.float32).reshape(actions.shape)
                want_memory = np.fromfile(stem + ".memory.f32", dtype=np.float32).reshape(memory.shape)
                checks.append(
                    {
                        "runtime": name,
                        "preset": preset,
                        "batch": batch,
                        "max_abs_difference_actions": float(np.abs(actions - want_actions).max()),
                        "max_abs_difference_memory": float(np.abs(memory - want_memory).max()),
                    }
                )
    if args.check:
        worst = 0.0
        for c in checks:
            d = max(c["max_abs_difference_actions"], c["max_abs_difference_memory"])
            worst = max(worst, d)
            print(f"{c['runtime']} {c['preset']} batch {c['batch']}: max |difference| actions "
                  f"{c['max_abs_difference_actions']:.2e}, memory {c['max_abs_difference_memory']:.2e}")
        if not worst <= args.tolerance:  # NaN fails too
            sys.exit(f"act_runtimes.py: the ONNX export differs from libtorch by {worst:e} > {args.tolerance:e}")
        return
    ready = {
        "ready": True,
        "onnxruntime": ort.__version__,
        "openvino": ov.__version__,
        "threads": args.threads,
        "checks_against_libtorch": checks,
    }
    print(json.dumps(ready), flush=True)
    for line in sys.stdin:
        words = line.split()
        if not words:
            continue
        if words == ["quit"]:
            break
        if len(words) != 3 or words[2] not in MEASURES:
            sys.exit(f"act_runtimes.py: cannot read {line.strip()!r}: use RUNTIME PRESET infer1|infer8, or quit")
        runtime, preset, measure = words
        batch = MEASURES[measure]
        run = runners.get((runtime, preset, batch))
        if run is None:
            sys.exit(f"act_runtimes.py: no {runtime} graph for {preset} at batch {batch}")
        feeds = inputs[(preset, batch)]
        start = time.perf_counter()
        run(feeds)
        print(f"{(time.perf_counter() - start) * 1e3:.6f}", flush=True)


if __name__ == "__main__":
    main()
