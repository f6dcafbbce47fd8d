//! `cargo xtask numerics-check [--cpus A,B,...] [--configs C,D] [--out FILE]`:
//! does portable numerics give the same bits on other CPUs? Runs
//! `host-harness numerics` (the probe) and one golden episode (transfer-human,
//! `fixed_k100`, seed 900000) on this CPU and under `qemu-x86_64 -cpu MODEL`
//! for each model (another vendor, other cache sizes; TCG emulates up to
//! AVX2), in each configuration (`portable`, `native`: ATen's kernels;
//! `portable-onednn`: portable with `--act-kernels onednn`), and writes every
//! hash to `results/numerics/portability.json`. A portable configuration
//! passes when all its hashes agree; native shows what it guards against.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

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
    let out = cmd.output().with_context(|| format!("cannot run host-harness on {cpu} (is qemu-user installed?)"))?;
    if !out.status.success() {
        bail!("host-harness {} on {cpu} failed:\n{}", args.join(" "), String::from_utf8_lossy(&out.stderr));
    }
    Ok(String::from_utf8_lossy(&out.stdout).to_string())
}

fn measure(root: &Path, scratch: &Path, cpu: &str, config: (&'static str, &str, &str)) -> Result<Row> {
    let (name, mode, kernels) = config;
    let started = Instant::now();
    let numerics = ["--numerics", mode, "--act-kernels", kernels, "--threads", "1"];
    let fingerprint: Value = serde_json::from_str(&harness(root, cpu, &[&numerics[..], &["numerics"]].concat())?)?;
    let out = scratch.join(format!("{cpu}-{name}.json"));
    let _ = std::fs::remove_file(&out);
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
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&out)?)?;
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
    let mut out = root.join("results/numerics/portability.json");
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
            "--out" => out = it.next().context("--out needs a file")?.into(),
            other => bail!("numerics-check: unknown option {other}"),
        }
    }
    crate::setup::run(root)?;
    let status = crate::cargo().args(["build", "--release", "-p", "host-harness"]).status()?;
    if !status.success() {
        bail!("cargo build host-harness failed");
    }
    let scratch = root.join("target/numerics-check");
    std::fs::create_dir_all(&scratch)?;
    let mut rows = Vec::new();
    for cpu in std::iter::once("host").chain(cpus.split(',').map(str::trim).filter(|c| !c.is_empty())) {
        for &config in &configs {
            println!("numerics-check: {cpu}, {} (under QEMU: minutes)", config.0);
            let row = measure(root, &scratch, cpu, config)?;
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
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&out, serde_json::to_string_pretty(&doc)? + "\n")?;
    println!("numerics-check: distinct results per configuration {per_config:?}; wrote {}", out.display());
    let differing: Vec<&str> =
        configs.iter().filter(|c| c.1 == "portable" && distinct(c.0) != 1).map(|c| c.0).collect();
    if !differing.is_empty() {
        bail!("portable numerics differ between CPUs ({}): see {}", differing.join(", "), out.display());
    }
    Ok(())
}
