//! `cargo xtask numerics-check [--cpus A,B,...] [--configs C,D] [--out FILE [--replace]]`:
//! does portable numerics give the same bits on other CPUs? Runs
//! `host-harness numerics` (the probe) and one golden episode (transfer-human,
//! `fixed_k100`, seed 900000) on this CPU and under `qemu-x86_64 -cpu MODEL`
//! for each model (another vendor, other cache sizes; TCG emulates up to
//! AVX2), in each configuration (`portable`, `native`: ATen's kernels;
//! `portable-onednn`: portable with `--act-kernels onednn`), and writes every
//! hash to `results/numerics/portability.json` (which it regenerates; a
//! file named by `--out` is replaced only with `--replace`). A portable
//! configuration passes when all its hashes agree; native shows what it
//! guards against.
//!
//! `cargo xtask bench-numerics` ([`bench`]) times what portable numerics
//! cost: ACT's inference under both, interleaved.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use guarded_io::child::dies_with_parent;
use guarded_io::input::read_json;
use guarded_io::Output;
use serde_json::{json, Value};

use crate::outputs::{fresh_folder, result_file};
use crate::peers::{interleaved, median};
use crate::server::Server;

/// Where the check writes unless told (`--out`): the committed result.
const DEFAULT_OUT: &str = "results/numerics/portability.json";

/// Emulated CPU models by default: Intel client and server parts and AMD.
const DEFAULT_CPUS: &str = "Haswell-v4,Skylake-Client-v4,EPYC-Rome-v2";

/// The configurations checked by default: (name, `--numerics`, `--act-kernels`).
const CONFIGS: [(&str, &str, &str); 3] =
    [("portable", "portable", "aten"), ("native", "native", "aten"), ("portable-onednn", "portable", "onednn")];

/// One run's hashes.
struct Row {
    cpu: String,
    config: &'static str,
    cpu_model: String,
    probe: String,
    targets_hash: u64,
    seconds: f64,
}

/// Runs host-harness, under QEMU unless `cpu` is `host`; returns stdout.
fn harness(root: &Path, cpu: &str, args: &[&str]) -> Result<String> {
    let binary = root.join("target/release/host-harness");
    let mut cmd = if cpu == "host" {
        Command::new(&binary)
    } else {
        let mut c = Command::new("qemu-x86_64");
        c.args(["-cpu", cpu]).arg(&binary);
        c
    };
    cmd.current_dir(root).args(args).env_remove("KSEL_NUMERICS").env_remove("KSEL_ACT_KERNELS");
    let out = dies_with_parent(&mut cmd)
        .output()
        .with_context(|| format!("cannot run host-harness on {cpu} (is qemu-user installed?)"))?;
    if !out.status.success() {
        bail!("host-harness {} on {cpu} failed:\n{}", args.join(" "), String::from_utf8_lossy(&out.stderr));
    }
    Ok(String::from_utf8_lossy(&out.stdout).to_string())
}

/// Runs the probe and the golden episode on `cpu` in `config`; the eval
/// file goes to `scratch/<run>-<cpu>-<config>.json` (`run` numbers them,
/// so that no run continues another's file).
fn measure(root: &Path, scratch: &Path, run: usize, cpu: &str, config: (&'static str, &str, &str)) -> Result<Row> {
    let (name, mode, kernels) = config;
    let started = Instant::now();
    let numerics = ["--numerics", mode, "--act-kernels", kernels, "--threads", "1"];
    let fingerprint: Value = serde_json::from_str(&harness(root, cpu, &[&numerics[..], &["numerics"]].concat())?)?;
    let out = scratch.join(format!("{run:02}-{cpu}-{name}.json"));
    let out_arg = out.to_string_lossy().to_string();
    harness(
        root,
        cpu,
        &[
            &numerics[..],
            &[
                "eval",
                "--task",
                "sim_transfer_cube_human",
                "--policies",
                "fixed_k100",
                "--episodes",
                "1",
                "--seed-start",
                "900000",
                "--out",
                &out_arg,
            ],
        ]
        .concat(),
    )?;
    let doc: Value = read_json(&out, "an eval file")?;
    let episode = &doc["policies"]["fixed_k100"]["per_episode"][0];
    Ok(Row {
        cpu: cpu.to_string(),
        config: name,
        cpu_model: fingerprint["cpu"]["model"].as_str().context("`numerics` printed no cpu.model")?.to_string(),
        probe: fingerprint["probe"].as_str().context("`numerics` printed no probe")?.to_string(),
        targets_hash: episode["targets_hash"].as_u64().context("the eval file has no targets_hash")?,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Runs the check (see the module docs).
pub fn check(root: &Path, args: &[String]) -> Result<()> {
    let mut cpus = DEFAULT_CPUS.to_string();
    let mut out = root.join(DEFAULT_OUT);
    let (mut named, mut replace) = (false, false);
    let mut configs: Vec<(&'static str, &str, &str)> = CONFIGS.to_vec();
    let mut it = args.iter();
    while let Some(arg) = it.next() {
        match arg.as_str() {
            "--cpus" => cpus = it.next().context("--cpus needs a comma-separated list of QEMU CPU models")?.clone(),
            "--configs" => {
                let names = it.next().context("--configs needs a comma-separated list of configurations")?;
                configs = names
                    .split(',')
                    .map(|n| {
                        CONFIGS.iter().find(|c| c.0 == n.trim()).copied().with_context(|| {
                            let known: Vec<&str> = CONFIGS.iter().map(|c| c.0).collect();
                            format!("--configs: unknown configuration {n:?} (known: {})", known.join(", "))
                        })
                    })
                    .collect::<Result<_>>()?;
            }
            "--out" => {
                out = it.next().context("--out needs a file")?.into();
                named = true;
            }
            "--replace" => replace = true,
            other => bail!("numerics-check: unknown option {other}"),
        }
    }
    // Checked and locked before the minutes under QEMU: the committed
    // result is this command's to regenerate, a file the user named is not.
    let out = Output::file(&out).replace(replace || !named).open()?;
    crate::setup::run(root)?;
    let status = crate::cargo().args(["build", "--release", "-p", "host-harness"]).status()?;
    if !status.success() {
        bail!("cargo build host-harness failed");
    }
    let scratch = root.join("target/numerics-check");
    let _scratch = fresh_folder(&scratch)?;
    let mut rows = Vec::new();
    for cpu in std::iter::once("host").chain(cpus.split(',').map(str::trim).filter(|c| !c.is_empty())) {
        for &config in &configs {
            println!("numerics-check: {cpu}, {} (under QEMU: minutes)", config.0);
            let row = measure(root, &scratch, rows.len(), cpu, config)?;
            println!(
                "  {} probe {} episode targets {:016x} ({:.0} s)",
                row.cpu_model, row.probe, row.targets_hash, row.seconds
            );
            rows.push(row);
        }
    }
    // Distinct (probe, episode) results per configuration.
    let distinct = |config: &str| {
        let hashes: std::collections::BTreeSet<(String, u64)> =
            rows.iter().filter(|r| r.config == config).map(|r| (r.probe.clone(), r.targets_hash)).collect();
        hashes.len()
    };
    let per_config: serde_json::Map<String, Value> =
        configs.iter().map(|c| (c.0.to_string(), json!(distinct(c.0)))).collect();
    let names: Vec<&str> = configs.iter().map(|c| c.0).collect();
    let doc = json!({
        "about": "cargo xtask numerics-check: the numerics probe and one golden episode (sim_transfer_cube_human, \
                  fixed_k100, seed 900000) on this CPU and under qemu-x86_64 -cpu MODEL, one thread",
        "command": format!("cargo xtask numerics-check --cpus {cpus} --configs {}", names.join(",")),
        "distinct_results": per_config,
        "rows": rows.iter().map(|r| json!({
            "cpu": r.cpu, "config": r.config, "cpuid_model": r.cpu_model, "probe": r.probe,
            "targets_hash": format!("{:016x}", r.targets_hash), "seconds": (r.seconds * 10.0).round() / 10.0,
        })).collect::<Vec<_>>(),
    });
    out.write_json(&doc)?;
    println!("numerics-check: distinct results per configuration {per_config:?}; wrote {}", out.path().display());
    let differing: Vec<&str> =
        configs.iter().filter(|c| c.1 == "portable" && distinct(c.0) != 1).map(|c| c.0).collect();
    if !differing.is_empty() {
        bail!("portable numerics differ between CPUs ({}): see {}", differing.join(", "), out.path().display());
    }
    Ok(())
}

/// `cargo xtask bench-numerics [--reps N] [--presets A,B]`: ACT's inference
/// in portable against native numerics, one thread each, two
/// `host-harness bench act --serve` processes timed repetition by
/// repetition (A B, B A, ...). Writes `results/bench/numerics.json`.
pub fn bench(root: &Path, reps: usize, presets: &str) -> Result<()> {
    let out = result_file(&root.join("results/bench/numerics.json"))?;
    let status = crate::cargo().args(["build", "--release", "-p", "host-harness"]).status()?;
    ensure!(status.success(), "cargo build host-harness failed");
    let harness = root.join("target/release/host-harness");
    let spawn = |mode: &str| -> Result<(Server, Value)> {
        let mut cmd = Command::new(&harness);
        cmd.current_dir(root).env_remove("KSEL_NUMERICS");
        cmd.args(["--numerics", mode, "--threads", "1", "bench", "act", "--serve", "--presets", presets]);
        let mut server = Server::spawn(&format!("host-harness --numerics {mode} bench act --serve"), cmd)?;
        let shapes: Value = serde_json::from_str(&server.read_line()?).context("the shapes line of bench act")?;
        Ok((server, shapes))
    };
    let (mut portable, shapes) = spawn("portable")?;
    let (mut native, native_shapes) = spawn("native")?;
    let mut rows = Vec::new();
    for row in shapes["presets"].as_array().context("no presets in the shapes line")? {
        let preset = row["preset"].as_str().context("a preset without a name")?.to_string();
        let mut out = json!({"preset": preset, "image": row["image"], "parameters": row["parameters"]});
        for (measure, key) in [("infer1", "inference_batch1_ms"), ("infer8", "inference_batch8_ms")] {
            let (a, b) = interleaved(
                |_, _| reps,
                || portable.time_ms(&preset, measure),
                || native.time_ms(&preset, measure),
                || std::thread::sleep(std::time::Duration::from_millis(50)),
            )?;
            let (pa, na) = (median(&a), median(&b));
            println!("bench-numerics: {preset} {key}: portable {pa:.1} ms, native {na:.1} ms ({:.2}x)", pa / na);
            out[format!("portable_{key}")] = json!(pa);
            out[format!("native_{key}")] = json!(na);
            out[format!("portable_over_native_{key}")] = json!(pa / na);
            out[format!("portable_{key}_reps")] = json!(a);
            out[format!("native_{key}_reps")] = json!(b);
        }
        rows.push(out);
    }
    portable.quit()?;
    native.quit()?;
    let doc = json!({
        "about": "ACT inference (z = 0, random inputs) under portable and native numerics, one thread each; \
                  medians of interleaved repetitions (A B, B A, ...)",
        "command": format!("cargo xtask bench-numerics --reps {reps} --presets {presets}"),
        "load_average_1min_at_start": shapes["load_average_1min_at_start"],
        "portable": shapes["numerics"],
        "native": native_shapes["numerics"],
        "presets": rows,
    });
    out.write_json(&doc)?;
    println!("bench-numerics: wrote {}", out.path().display());
    Ok(())
}
