//! `cargo xtask bench-runtimes [--threads 1,2] [--reps N] [--presets cpu]
//! [--pause-ms N]`: ACT's inference in libtorch (ATen's kernels, and
//! `--act-kernels onednn`) against ONNX Runtime and OpenVINO, on the same
//! network, weights and inputs, one interleaved run per thread count.
//!
//! `--act-kernels openvino` (the exported graph on OpenVINO, from Rust) is
//! a fifth side.
//!
//! `host-harness bench act --serve` builds each preset (random weights,
//! seed 0) and exports it as ONNX at batch 1 and 8 with its inputs and
//! outputs; `xtask/peers/act_runtimes.py` loads the graphs into both
//! runtimes and checks their outputs against libtorch's. Then every
//! repetition times every side once, in an order that rotates from
//! one repetition to the next, so that a drift in this machine's speed hits
//! all alike. Writes `results/bench/act_runtimes.json`: medians, the
//! ratios to libtorch and to OpenVINO, GFLOP/s and the fraction of the f32
//! peak of the cores in use (one core's, measured by `bench act`, times the
//! thread count), and the output differences.
//!
//! The Python side lives in `target/runtimes-venv`, from the wheels pinned
//! in `pins::RUNTIME_WHEELS` (sha256-checked by pip).

use std::path::Path;
use std::process::Command;

use anyhow::{bail, ensure, Context, Result};
use guarded_io::child::dies_with_parent;
use serde_json::{json, Value};

use crate::outputs::{owned_file, result_file};
use crate::peers::{median, run};
use crate::pins::{Wheel, RUNTIME_WHEELS};
use crate::server::Server;

/// What one run measures.
pub struct RuntimesOptions {
    threads: Vec<i32>,
    reps: usize,
    presets: Vec<String>,
    pause_ms: u64,
}

impl RuntimesOptions {
    /// Parses the command line after `bench-runtimes`.
    pub fn parse(args: &[String]) -> Result<Self> {
        let mut o = RuntimesOptions { threads: vec![1, 2], reps: 40, presets: vec!["cpu".into()], pause_ms: 50 };
        let mut it = args.iter();
        while let Some(arg) = it.next() {
            let mut value = || it.next().with_context(|| format!("{arg} needs a value"));
            match arg.as_str() {
                "--threads" => {
                    o.threads = value()?
                        .split(',')
                        .map(|t| t.trim().parse().with_context(|| format!("--threads: {t:?} is not a number")))
                        .collect::<Result<_>>()?
                }
                "--reps" => o.reps = value()?.parse().context("--reps needs a number")?,
                "--presets" => o.presets = value()?.split(',').map(|p| p.trim().to_string()).collect(),
                "--pause-ms" => o.pause_ms = value()?.parse().context("--pause-ms needs a number")?,
                other => bail!("bench-runtimes: unknown option {other}"),
            }
        }
        ensure!(o.reps > 0, "--reps must be positive");
        ensure!(o.threads.iter().all(|&t| t >= 1), "--threads must be at least 1");
        Ok(o)
    }
}

/// Creates the venv from the pinned wheels unless its stamp says it is done.
fn ensure_venv(venv: &Path) -> Result<()> {
    pinned_venv(venv, &RUNTIME_WHEELS, "runtimes", "bench-runtimes: ONNX Runtime, OpenVINO, numpy: about 120 MB")
}

/// Creates `venv` with exactly `wheels` (hash-checked, without
/// dependencies) unless its `<name>-installed.txt` stamp says it holds them;
/// `what` names it in the message printed when it is made.
pub fn pinned_venv(venv: &Path, wheels: &[Wheel], name: &str, what: &str) -> Result<()> {
    let stamp = venv.join(format!("{name}-installed.txt"));
    let requirements: String =
        wheels.iter().map(|w| format!("{} --hash=sha256:{}\n", w.requirement, w.sha256)).collect();
    if std::fs::read_to_string(&stamp).is_ok_and(|s| s == requirements) {
        return Ok(());
    }
    println!("creating {} ({what})", venv.display());
    run(Command::new("python3").args(["-m", "venv"]).arg(venv), "python3 -m venv")?;
    let file = venv.join("requirements.txt");
    owned_file(&file, requirements.as_bytes())?;
    run(
        Command::new(venv.join("bin").join("pip"))
            .args(["install", "-q", "--no-deps", "--require-hashes", "--only-binary", ":all:", "-r"])
            .arg(&file),
        &format!("pip install ({name}: pinned wheels)"),
    )?;
    owned_file(&stamp, requirements.as_bytes())
}

/// The sides: name, which server, and the command that times `measure` of
/// `preset` on it. `harness_openvino` is this project's OpenVINO backend
/// (`--act-kernels openvino`), called from Rust; `openvino` the same runtime
/// from Python.
const SIDES: [(&str, Host); 5] = [
    ("tch", Host::Harness(None)),
    ("tch_onednn", Host::Harness(Some("onednn"))),
    ("harness_openvino", Host::Harness(Some("openvino"))),
    ("onnxruntime", Host::Runtimes("ort")),
    ("openvino", Host::Runtimes("openvino")),
];

/// The side every other is compared with besides tch: the fastest exact runtime.
const REFERENCE_SIDE: &str = "openvino";

#[derive(Clone, Copy)]
enum Host {
    /// `host-harness bench act --serve`, with these kernels (None: ATen's).
    Harness(Option<&'static str>),
    /// `act_runtimes.py --serve`, this runtime.
    Runtimes(&'static str),
}

impl Host {
    fn command(self, preset: &str, measure: &str) -> String {
        match self {
            Host::Harness(None) => format!("{preset} {measure}"),
            Host::Harness(Some(kernels)) => format!("{preset} {measure} {kernels}"),
            Host::Runtimes(runtime) => format!("{runtime} {preset} {measure}"),
        }
    }
}

/// Starts `host-harness bench act --serve` (`cmd`) and has it export every
/// preset it serves into `dir`; returns the server, its shapes line and the
/// presets' image sizes (`{preset: [H, W]}`, for act_runtimes.py).
fn export_presets(cmd: Command, dir: &Path) -> Result<(Server, Value, Value)> {
    let mut tch = Server::spawn("host-harness bench act --serve", cmd)?;
    let shapes: Value = serde_json::from_str(&tch.read_line()?).context("the shapes line of bench act --serve")?;
    let mut sizes = serde_json::Map::new();
    for row in shapes["presets"].as_array().context("no presets in the shapes line")? {
        let preset = row["preset"].as_str().context("a preset without a name")?;
        let answer = tch.ask(&format!("{preset} export {}", dir.display()))?;
        ensure!(answer == "exported", "bench act --serve answered {answer:?} to export");
        sizes.insert(preset.to_string(), row["image"].clone());
    }
    Ok((tch, shapes, Value::Object(sizes)))
}

/// One thread count's run: every side and measure, and the output checks.
fn run_threads(root: &Path, python: &Path, options: &RuntimesOptions, threads: i32) -> Result<Value> {
    let harness = root.join("target/release/host-harness");
    let presets = options.presets.join(",");
    let mut cmd = Command::new(&harness);
    cmd.args(["--numerics", "portable", "--threads", &threads.to_string(), "bench", "act", "--serve"])
        .args(["--presets", &presets])
        .env_remove("KSEL_ACT_KERNELS")
        .env_remove("KSEL_NUMERICS");
    let onnx = root.join("target/runtimes/onnx");
    let (mut tch, shapes, sizes) = export_presets(cmd, &onnx)?;
    let mut cmd = Command::new(python);
    cmd.arg(root.join("xtask/peers/act_runtimes.py"))
        .arg("--serve")
        .arg(&onnx)
        .args(["--presets", &presets, "--threads", &threads.to_string()])
        .arg("--image-sizes")
        .arg(sizes.to_string());
    let mut peer = Server::spawn("act_runtimes.py --serve", cmd)?;
    let ready: Value = serde_json::from_str(&peer.read_line()?).context("the ready line of act_runtimes.py")?;
    ensure!(ready["ready"] == json!(true), "act_runtimes.py said {ready}, not ready");

    let peak = shapes["f32_peak_gflops"].as_f64();
    let pause = || std::thread::sleep(std::time::Duration::from_millis(options.pause_ms));
    let mut rows = Vec::new();
    for row in shapes["presets"].as_array().context("no presets")? {
        let preset = row["preset"].as_str().context("a preset without a name")?;
        for (i, measure) in ["infer1", "infer8"].into_iter().enumerate() {
            let flops = row["inference_flops"][i].as_f64().context("no inference_flops in the shapes line")?;
            let mut time = |side: usize| -> Result<f64> {
                let host = SIDES[side].1;
                let command = host.command(preset, measure);
                match host {
                    Host::Harness(_) => tch.time_command(&command),
                    Host::Runtimes(_) => peer.time_command(&command),
                }
            };
            for side in 0..SIDES.len() {
                time(side)?; // warm-up
                pause();
            }
            let mut times = vec![Vec::with_capacity(options.reps); SIDES.len()];
            for rep in 0..options.reps {
                for k in 0..SIDES.len() {
                    let side = (rep + k) % SIDES.len();
                    times[side].push(time(side)?);
                    pause();
                }
            }
            let medians: Vec<f64> = times.iter().map(|t| median(t)).collect();
            let reference = SIDES.iter().position(|(n, _)| *n == REFERENCE_SIDE).expect("the reference is a side");
            let (tch_ms, openvino_ms) = (medians[0], medians[reference]);
            let mut sides = serde_json::Map::new();
            for (side, (name, _)) in SIDES.iter().enumerate() {
                let ms = medians[side];
                let gflops = flops / ms / 1e6;
                sides.insert(
                    name.to_string(),
                    json!({
                        "ms": ms,
                        "ms_reps": times[side],
                        "time_vs_tch": ms / tch_ms,
                        "time_vs_openvino": ms / openvino_ms,
                        "gflops": gflops,
                        "fraction_of_peak": peak.map(|p| gflops / (p * f64::from(threads))),
                    }),
                );
            }
            println!(
                "bench-runtimes: {threads} thread(s), {preset} {measure}: {}",
                SIDES.iter().zip(&medians).map(|((n, _), m)| format!("{n} {m:.2} ms")).collect::<Vec<_>>().join(", ")
            );
            rows.push(json!({"preset": preset, "measure": measure, "flops": flops, "sides": sides}));
        }
    }
    tch.quit()?;
    peer.quit()?;
    Ok(json!({
        "threads": threads,
        "tch_numerics": shapes["numerics"],
        "f32_peak_gflops": peak,
        "load_average_1min_at_start": shapes["load_average_1min_at_start"],
        "onnxruntime": ready["onnxruntime"],
        "openvino": ready["openvino"],
        "checks_against_libtorch": ready["checks_against_libtorch"],
        "rows": rows,
    }))
}

/// Largest |difference| from libtorch that `check_export` lets the two
/// runtimes have, in normalised action units and encoder-output units
/// (measured: 1.1e-5 at most, the smoke preset at batch 8).
const EXPORT_TOLERANCE: f64 = 5e-5;

/// The ONNX export run in ONNX Runtime and OpenVINO against libtorch's own
/// outputs, for the smoke and cpu presets at batch 1 and 8 (`cargo xtask
/// test` runs it with the test build's `harness`).
pub fn check_export(root: &Path, harness: &Path) -> Result<()> {
    let venv = root.join("target/runtimes-venv");
    ensure_venv(&venv)?;
    let presets = "smoke,cpu";
    let mut cmd = Command::new(harness);
    cmd.args(["bench", "act", "--serve", "--presets", presets]).env_remove("KSEL_ACT_KERNELS");
    let dir = root.join("target/runtimes/check");
    let (tch, _, sizes) = export_presets(cmd, &dir)?;
    tch.quit()?;
    run(
        dies_with_parent(&mut Command::new(venv.join("bin").join("python")))
            .arg(root.join("xtask/peers/act_runtimes.py"))
            .arg("--check")
            .arg(&dir)
            .args(["--presets", presets, "--tolerance", &EXPORT_TOLERANCE.to_string()])
            .arg("--image-sizes")
            .arg(sizes.to_string()),
        "act_runtimes.py --check (the ONNX export against libtorch)",
    )
}

/// Runs the comparison (see the module docs).
pub fn bench_runtimes(root: &Path, options: RuntimesOptions) -> Result<()> {
    // Checked and locked before any work: the command regenerates it.
    let out = result_file(&root.join("results/bench/act_runtimes.json"))?;
    let venv = root.join("target/runtimes-venv");
    ensure_venv(&venv)?;
    let status = crate::cargo().args(["build", "--release", "-p", "host-harness"]).status()?;
    ensure!(status.success(), "cargo build host-harness failed");
    let python = venv.join("bin").join("python");
    let runs = options.threads.iter().map(|&t| run_threads(root, &python, &options, t)).collect::<Result<Vec<_>>>()?;
    let doc = json!({
        "about": "ACT's inference (batch 1 and 8, z = 0) in libtorch (tch: ATen's kernels, the numerics of the \
                  committed results; tch_onednn: --act-kernels onednn; harness_openvino: --act-kernels openvino, \
                  the export on OpenVINO called from host-harness) against ONNX Runtime (every graph \
                  optimisation) and OpenVINO (CPU, f32 precision hint) from Python, on the same network, weights \
                  and inputs (host-harness's ONNX export). Portable numerics for libtorch. Each repetition times \
                  every side once, in a rotating order; values are medians.",
        "command": format!(
            "cargo xtask bench-runtimes --threads {} --reps {} --presets {} --pause-ms {}",
            options.threads.iter().map(i32::to_string).collect::<Vec<_>>().join(","),
            options.reps,
            options.presets.join(","),
            options.pause_ms
        ),
        "reps": options.reps,
        "runs": runs,
    });
    out.write_json(&doc)?;
    println!("bench-runtimes: wrote {}", out.path().display());
    Ok(())
}
