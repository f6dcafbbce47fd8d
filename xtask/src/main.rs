//! `cargo xtask <command>`: project orchestration.
//!
//! * `setup`: install the native stacks (see `setup.rs`); idempotent.
//! * `test`: setup, then the whole suite: host workspace tests (which include
//!   the QEMU firmware tests) and a short decoder fuzz run. Ends with
//!   `N passed, N failed`.
//! * `run [--task T|all] [--episodes N] [--te-episodes N]`: setup, then the
//!   main job on the shipped weights (default transfer-human: vanilla ACT,
//!   the shipped selectors and temporal ensembling on the first
//!   --te-episodes seeds, an MCU-in-the-loop set, the comparison with TE, the
//!   table and plots, into target/run/);
//!   `run --from-scratch --preset smoke|cpu [--task T]`: the whole pipeline
//!   (record, train ACT, train the selector, export, evaluate on the host and
//!   with the MCU in the loop) into target/pipeline/.
//! * `fuzz [SECONDS]`: fuzz the `.ksel` decoder and the link decoder (both
//!   directions) for SECONDS (default 60); prints the input counts.
//! * `firmware`: build the firmware and boot its smoke image under QEMU.
//! * `flash-image --weights FILE.ksel --out FILE.bin [--replace]`: the binary
//!   one would flash (firmware at 0, selector image at its slot).
//! * `fw-report`: measure the firmware; regenerates `results/firmware.{json,md}`.
//! * `manifest`: hash every file under `weights/` into `weights/manifest.json`.
//! * `bench-peers`: the simulation and ACT against gym-aloha and PyTorch
//!   eager on this machine (see `peers.rs`).
//! * `render-reference`: gym-aloha's frames for the renderer test (see `render.rs`).
//! * `bench-numerics [--reps N]`: ACT's inference, portable against native
//!   numerics, interleaved (see `numerics.rs`).
//! * `numerics-check [--cpus A,B] [--configs ..] [--out F [--replace]]`:
//!   the golden episodes under emulated CPUs, portable against native
//!   numerics and portable with oneDNN's kernels (see `numerics.rs`).
//! * `bench-runtimes`: ACT's inference in libtorch (both kernel choices)
//!   against ONNX Runtime and OpenVINO on the same network (see `runtimes.rs`).
//! * `check-export`: the ONNX export in both runtimes against libtorch's
//!   outputs (part of `test`).
//!
//! Every file and folder xtask writes goes through `guarded_io::Output`
//! (see `outputs.rs`); only setup's `.deps/` is written directly. The long
//! children (host-harness, QEMU, the Python peers) die with xtask.

mod firmware;
mod lerobot;
mod lerobot_plugin;
mod numerics;
mod outputs;
mod peers;
mod pins;
mod pipeline;
mod python;
mod render;
mod runtimes;
mod server;
mod setup;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use guarded_io::child::dies_with_parent;
use guarded_io::input::read_json;

const USAGE: &str = "usage: cargo xtask <setup | test | run [--task T|all] [--episodes N] [--te-episodes N] [--from-scratch --preset smoke|cpu] | fuzz [SECONDS] | firmware | flash-image --weights W.ksel --out F.bin [--replace] | fw-report | manifest | render-reference | numerics-check [--cpus A,B] [--configs portable,native,portable-onednn] [--out F [--replace]] | bench-numerics [--reps N] [--presets A,B] | python [--build-only] | lerobot-fixtures | bench-peers --lerobot-eval [--episodes N] [--lerobot-episodes N] | bench-peers --lerobot-equal [--episodes N] [--lerobot-episodes N] [--rounds R] | bench-peers [--rounds N] [--reps N] [--pause-ms N] [--peer-malloc system|retained] | bench-runtimes [--threads 1,2] [--reps N] [--presets cpu] [--pause-ms N] | check-export>";

fn main() {
    if let Err(e) = real_main() {
        eprintln!("xtask: error: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = repo_root();
    match args.first().map(String::as_str) {
        Some("setup") => setup::run(&root),
        Some("test") => test(&root),
        Some("run") => pipeline::run(&root, &args[1..]),
        Some("fuzz") => {
            let secs = args.get(1).map(|s| s.parse::<f64>()).transpose().context("SECONDS must be a number")?;
            fuzz(&root, secs.unwrap_or(60.0)).map(|_| ())
        }
        Some("firmware") => {
            setup::run(&root)?;
            firmware::build_for_children(&root)?;
            firmware_smoke()
        }
        Some("flash-image") => {
            setup::run(&root)?;
            firmware::build_for_children(&root)?;
            let rest: Vec<&str> = args[1..].iter().map(String::as_str).collect();
            mcu_tool(&[&["flash-image"], rest.as_slice()].concat())
        }
        Some("manifest") => manifest(&root),
        Some("render-reference") => render::reference_frames(&root),
        Some("numerics-check") => numerics::check(&root, &args[1..]),
        Some("bench-numerics") => {
            let reps = flag_value(&args, "--reps").map(|v| v.parse::<usize>()).transpose()?.unwrap_or(20);
            let presets = flag_value(&args, "--presets").unwrap_or_else(|| "cpu,paper".into());
            numerics::bench(&root, reps, &presets)
        }
        Some("python") => {
            setup::run(&root)?;
            python::run_python(&root, args.iter().any(|a| a == "--build-only"))
        }
        Some("lerobot-plugin") => {
            setup::run(&root)?;
            lerobot_plugin::run_plugin(&root, &args[1..])
        }
        Some("lerobot-fixtures") => {
            setup::run(&root)?;
            lerobot::fixtures(&root)
        }
        Some("bench-peers") if args.iter().any(|a| a == "--lerobot-eval" || a == "--lerobot-equal") => {
            let number = |flag: &str, default: usize| -> Result<usize> {
                match args.iter().position(|a| a == flag) {
                    None => Ok(default),
                    Some(i) => {
                        args.get(i + 1).and_then(|v| v.parse().ok()).with_context(|| format!("{flag} needs a number"))
                    }
                }
            };
            setup::run(&root)?;
            if args.iter().any(|a| a == "--lerobot-equal") {
                let (rust, peer) = (number("--episodes", 10)?, number("--lerobot-episodes", 4)?);
                lerobot::bench_equal(&root, rust, peer, number("--rounds", 2)?)
            } else {
                let (rust, peer) = (number("--episodes", 10)?, number("--lerobot-episodes", 2)?);
                lerobot::bench_eval(&root, rust, peer)
            }
        }
        Some("bench-peers") => {
            let options = peers::PeersOptions::parse(&args[1..])?;
            setup::run(&root)?;
            peers::bench_peers(&root, options, harness, harness_cmd)?;
            // The same LeRobot ACT under LeRobot's eval and host-harness eval.
            lerobot::bench_eval(&root, 10, 2)
        }
        Some("check-export") => {
            setup::run(&root)?;
            let status = cargo().args(["build", "-p", "host-harness"]).status()?;
            ensure!(status.success(), "cargo build host-harness failed");
            runtimes::check_export(&root, &root.join("target/debug/host-harness"))
        }
        Some("bench-runtimes") => {
            let options = runtimes::RuntimesOptions::parse(&args[1..])?;
            setup::run(&root)?;
            runtimes::bench_runtimes(&root, options)
        }
        Some("fw-report") => {
            setup::run(&root)?;
            firmware::build_for_children(&root)?;
            // The command regenerates the committed report (documented).
            mcu_tool(&["report", "--out", "results/firmware.json", "--replace"])
        }
        _ => bail!("{USAGE}"),
    }
}

/// The value after `flag` in `args`, if any.
fn flag_value(args: &[String], flag: &str) -> Option<String> {
    args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).cloned()
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("xtask/ has a parent").to_path_buf()
}

/// The cargo that runs us (rustup's), for host builds.
fn cargo() -> Command {
    let mut cmd = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    cmd.current_dir(repo_root());
    cmd
}

/// `cargo run <args>`: cargo becomes the program it runs (it execs it), so
/// the program dies with xtask.
fn cargo_run(args: &[&str]) -> Command {
    let mut cmd = cargo();
    dies_with_parent(&mut cmd).arg("run").args(args);
    cmd
}

/// Passed and failed counts.
#[derive(Default, Debug, Clone, Copy)]
struct Tally {
    passed: usize,
    failed: usize,
}

/// Sums libtest's `test result: ... N passed; M failed; ...` lines.
fn tally(output: &str) -> Tally {
    let mut t = Tally::default();
    for line in output.lines().filter(|l| l.trim_start().starts_with("test result:")) {
        let count = |word: &str| -> usize {
            line.split(';')
                .find_map(|part| part.trim().strip_suffix(word).and_then(|n| n.trim().rsplit(' ').next()?.parse().ok()))
                .unwrap_or(0)
        };
        t.passed += count(" passed");
        t.failed += count(" failed");
    }
    t
}

/// Runs a command, echoing its output live, and returns stdout + stderr.
fn run_echoing(mut cmd: Command) -> Result<(bool, String)> {
    use std::io::{BufRead, BufReader};
    let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().context("spawning command")?;
    let stderr = child.stderr.take().expect("piped");
    let err_thread = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("{line}");
            all += &line;
            all += "\n";
        }
        all
    });
    let mut all = String::new();
    for line in BufReader::new(child.stdout.take().expect("piped")).lines().map_while(Result::ok) {
        println!("{line}");
        all += &line;
        all += "\n";
    }
    let status = child.wait()?;
    all += &err_thread.join().unwrap_or_default();
    Ok((status.success(), all))
}

fn test(root: &Path) -> Result<()> {
    let started = Instant::now();
    setup::run(root)?;
    let mut total = Tally::default();
    // The QEMU tests read the ELF files from KSEL_FIRMWARE_DIR.
    println!("xtask test: building the firmware");
    firmware::build_for_children(root)?;

    let suites: [(&str, &[&str]); 3] = [
        ("host workspace (with the QEMU firmware tests)", &["test", "--workspace", "--all-features", "--no-fail-fast"]),
        // As a newcomer runs it: no features (the tests that need `std` are skipped).
        ("selector-core without features", &["test", "-p", "selector-core", "--no-fail-fast"]),
        // The firmware's library built for the host (run from the root so
        // firmware-sim/.cargo/config.toml's thumbv7em target is not used); its
        // executor is selector-core's, tested with the host workspace above.
        (
            "firmware library on the host",
            &["test", "--manifest-path", "firmware-sim/Cargo.toml", "--lib", "--no-fail-fast"],
        ),
    ];
    for (what, args) in suites {
        println!("xtask test: {what}");
        let mut cmd = cargo();
        cmd.args(args);
        let (ok, output) = run_echoing(cmd)?;
        let t = tally(&output);
        total.passed += t.passed;
        total.failed += t.failed;
        if !ok && t.failed == 0 {
            // A build error or a crashed test binary: count it, never hide it.
            total.failed += 1;
            println!("xtask test: cargo test failed without a failing test (build error?)");
        }
    }

    // The test build's binary (the suites above built it).
    println!("xtask test: the ONNX export in ONNX Runtime and OpenVINO against libtorch");
    match runtimes::check_export(root, &root.join("target/debug/host-harness")) {
        Ok(()) => total.passed += 1,
        Err(e) => {
            println!("xtask test: the ONNX export check failed: {e:#}");
            total.failed += 1;
        }
    }

    println!("xtask test: the Python package (maturin, pytest, ruff)");
    match python::run_python(root, false) {
        Ok(()) => total.passed += 1,
        Err(e) => {
            println!("xtask test: the Python package failed: {e:#}");
            total.failed += 1;
        }
    }

    println!("xtask test: fuzzing the .ksel and link decoders for 20 s");
    match fuzz(root, 20.0) {
        Ok(()) => total.passed += 1,
        Err(e) => {
            println!("xtask test: fuzz failed: {e:#}");
            total.failed += 1;
        }
    }

    println!("xtask test: finished in {:.0} s", started.elapsed().as_secs_f64());
    println!("{} passed, {} failed", total.passed, total.failed);
    if total.failed > 0 {
        std::process::exit(1);
    }
    Ok(())
}

fn fuzz(_root: &Path, seconds: f64) -> Result<()> {
    let mut cmd = cargo_run(&[
        "--quiet",
        "--release",
        "-p",
        "selector-core",
        "--features",
        "std",
        "--example",
        "fuzz_decode",
        "--",
    ]);
    cmd.arg(format!("{seconds}"));
    // The fuzzer prints its input counts (image inputs, link frames in both
    // directions); they pass through to this command's output.
    let status = cmd.status().context("running the fuzzer")?;
    if !status.success() {
        bail!("the decoder fuzzer failed ({status})");
    }
    Ok(())
}

/// Runs the host-harness `mcu` tool (firmware build, QEMU, reports).
fn mcu_tool(args: &[&str]) -> Result<()> {
    let mut cmd = cargo_run(&["--quiet", "--release", "-p", "host-harness", "--bin", "mcu", "--"]);
    cmd.args(args);
    let status = cmd.status().context("running host-harness mcu")?;
    if !status.success() {
        bail!("`mcu {}` failed ({status})", args.join(" "));
    }
    Ok(())
}

fn firmware_smoke() -> Result<()> {
    mcu_tool(&["smoke"])
}

/// The command that runs `host-harness <args>` (release build).
fn harness_cmd(args: &[String]) -> Command {
    let mut cmd = cargo_run(&["--quiet", "--release", "-p", "host-harness", "--"]);
    cmd.args(args);
    cmd
}

/// Runs `host-harness <args>` (release build).
fn harness(args: &[String]) -> Result<()> {
    let mut cmd = harness_cmd(args);
    println!("xtask run: host-harness {}", args.join(" "));
    let status = cmd.status().context("running host-harness")?;
    if !status.success() {
        bail!("`host-harness {}` failed ({status})", args.join(" "));
    }
    Ok(())
}

/// Checks every shipped file under `weights/` against `weights/manifest.json`.
///
/// # Errors
/// Names each file that is missing, unlisted, or whose size or hash differs.
fn verify_manifest(root: &Path) -> Result<()> {
    let path = root.join("weights").join("manifest.json");
    let committed: serde_json::Value = read_json(&path, MANIFEST)?;
    let now = manifest_doc(root)?;
    let rows = |doc: &serde_json::Value| -> Result<std::collections::BTreeMap<String, serde_json::Value>> {
        let files = doc["files"].as_array().with_context(|| format!("{}: no `files` list", path.display()))?;
        files
            .iter()
            .map(|r| {
                let file = r["path"].as_str().with_context(|| format!("{}: a row without `path`", path.display()))?;
                Ok((file.to_string(), r.clone()))
            })
            .collect()
    };
    let (want, have) = (rows(&committed)?, rows(&now)?);
    let mut problems = Vec::new();
    for (file, row) in &want {
        match have.get(file) {
            None => problems.push(format!("weights/{file} is missing")),
            Some(r) if r != row => problems.push(format!("weights/{file} differs from its manifest entry")),
            Some(_) => {}
        }
    }
    problems
        .extend(have.keys().filter(|f| !want.contains_key(*f)).map(|f| format!("weights/{f} is not in the manifest")));
    if !problems.is_empty() {
        bail!("{} does not match the shipped files: {}", path.display(), problems.join("; "));
    }
    println!("xtask run: {} shipped files match weights/manifest.json", want.len());
    Ok(())
}

/// The manifest of `weights/`: every shipped file (path, bytes, sha256),
/// sorted, and the existing manifest's hand-written `notes` object (what
/// each file pairs with, how it was made, how it scored) and `rewrites`
/// (files rewritten without changing what they compute, with their earlier
/// hash; host-harness checks each).
fn manifest_doc(root: &Path) -> Result<serde_json::Value> {
    use sha2::{Digest, Sha256};
    let weights = root.join("weights");
    let path = weights.join("manifest.json");
    let old: serde_json::Value = if path.exists() { read_json(&path, MANIFEST)? } else { serde_json::json!({}) };
    let kept = |key: &str| old.get(key).cloned().unwrap_or_else(|| serde_json::json!({}));
    let (notes, rewrites) = (kept("notes"), kept("rewrites"));
    let mut files = Vec::new();
    let mut stack = vec![weights.clone()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).with_context(|| format!("reading {}", dir.display()))? {
            let p = entry?.path();
            if p == path || p.file_name().is_some_and(|n| NOT_SHIPPED.iter().any(|s| n == *s)) {
                continue;
            }
            if p.is_dir() {
                stack.push(p);
            } else {
                files.push(p);
            }
        }
    }
    files.sort();
    let rows: Vec<serde_json::Value> = files
        .iter()
        .map(|p| -> Result<serde_json::Value> {
            let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
            let digest = Sha256::digest(&bytes);
            let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
            let rel = p.strip_prefix(&weights).unwrap_or(p).to_string_lossy().replace('\\', "/");
            Ok(serde_json::json!({ "path": rel, "bytes": bytes.len(), "sha256": hex }))
        })
        .collect::<Result<_>>()?;
    Ok(serde_json::json!({ "files": rows, "notes": notes, "rewrites": rewrites }))
}

/// Names under `weights/` that are not shipped weights: the README, and
/// the manifest's own lock and temporary (guarded-io's) while `manifest`
/// writes it.
const NOT_SHIPPED: [&str; 3] = ["README.md", ".manifest.json.lock", ".manifest.json.partial"];

/// What `weights/manifest.json` is, for the messages of its reader.
const MANIFEST: &str = "the weights manifest (`cargo xtask manifest` writes it)";

/// Writes `weights/manifest.json` (see [`manifest_doc`]), which the command
/// regenerates, keeping its notes.
fn manifest(root: &Path) -> Result<()> {
    let out = outputs::result_file(&root.join("weights").join("manifest.json"))?;
    let doc = manifest_doc(root)?;
    out.write_json(&doc)?;
    println!("manifest: {} files -> {}", doc["files"].as_array().map_or(0, Vec::len), out.path().display());
    Ok(())
}

#[cfg(test)]
mod tests {
    /// The committed manifest lists exactly the shipped files, with their
    /// current hashes: a changed or added weight file without `cargo xtask
    /// manifest` fails here.
    #[test]
    fn manifest_matches_the_shipped_files() {
        let root = super::repo_root();
        let text = std::fs::read_to_string(root.join("weights/manifest.json")).unwrap();
        let committed: serde_json::Value = serde_json::from_str(&text).unwrap();
        let now = super::manifest_doc(&root).unwrap();
        assert_eq!(committed["files"], now["files"], "weights/manifest.json is stale: run `cargo xtask manifest`");
    }

    /// `cargo xtask run` refuses shipped weights that differ from the
    /// manifest, naming the file.
    #[test]
    fn a_changed_weight_file_fails_the_manifest_check() {
        let root = std::env::temp_dir().join(format!("xtask-manifest-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(root.join("weights/act")).unwrap();
        std::fs::write(root.join("weights/act/model.safetensors"), b"weights").unwrap();
        super::manifest(&root).unwrap();
        super::verify_manifest(&root).unwrap();
        // Regenerating keeps the hand-written notes and rewrites.
        let path = root.join("weights/manifest.json");
        let mut doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        doc["rewrites"] = serde_json::json!({"act/model.safetensors": {"from_sha256": "ab"}});
        doc["notes"] = serde_json::json!({"act": "why"});
        std::fs::write(&path, doc.to_string()).unwrap();
        super::manifest(&root).unwrap();
        let kept: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!((&kept["rewrites"], &kept["notes"]), (&doc["rewrites"], &doc["notes"]));
        std::fs::write(root.join("weights/act/model.safetensors"), b"weightz").unwrap();
        let err = super::verify_manifest(&root).unwrap_err().to_string();
        assert!(err.contains("weights/act/model.safetensors differs"), "{err}");
        std::fs::write(root.join("weights/extra.ksel"), b"x").unwrap();
        let err = super::verify_manifest(&root).unwrap_err().to_string();
        assert!(err.contains("weights/extra.ksel is not in the manifest"), "{err}");
        std::fs::remove_dir_all(&root).unwrap();
    }

    /// Calls that write, create or remove files directly, outside guarded-io.
    const DIRECT_WRITES: &[&str] = &[
        "fs::write(",
        "File::create",
        "OpenOptions",
        "create_dir(",
        "create_dir_all(",
        "remove_file(",
        "remove_dir(",
        "remove_dir_all(",
        "fs::rename(",
        "fs::copy(",
        "fs::hard_link(",
        "fs::symlink(",
        "set_permissions(",
    ];

    /// The direct writes in `text` before its tests, comments left out.
    fn direct_writes(text: &str) -> Vec<String> {
        text.lines()
            .take_while(|l| !l.starts_with("#[cfg(test)]"))
            .filter(|l| !l.trim_start().starts_with("//"))
            .filter(|l| DIRECT_WRITES.iter().any(|call| l.contains(call)))
            .map(|l| l.trim().to_string())
            .collect()
    }

    /// Every file and folder xtask's commands write goes through
    /// guarded_io::Output, except in files that own a tree no user keeps;
    /// each of those says so, and why, on its first line
    /// (`// direct-writes: <reason>`), and no other file carries the line.
    #[test]
    fn direct_writes_only_where_the_first_line_says_why() {
        let src = super::repo_root().join("xtask/src");
        let mut broken = Vec::new();
        let mut allowed = Vec::new();
        for entry in std::fs::read_dir(&src).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            let name = path.file_name().unwrap().to_string_lossy().to_string();
            let reason = text.lines().next().and_then(|l| l.strip_prefix("// direct-writes: ")).map(str::trim);
            let writes = direct_writes(&text);
            match (reason, writes.is_empty()) {
                (Some(""), _) => broken.push(format!("{name}: its direct-writes line gives no reason")),
                (Some(_), true) => broken.push(format!("{name}: says direct-writes but writes nothing directly")),
                (Some(_), false) => allowed.push(name),
                (None, false) => broken.push(format!(
                    "{name}: writes directly ({}); use guarded_io::Output, or say why on the first line",
                    writes.join("; ")
                )),
                (None, true) => {}
            }
        }
        assert!(broken.is_empty(), "{}", broken.join("\n"));
        assert_eq!(allowed, ["setup.rs"], "keep the direct writers few");
    }

    #[test]
    fn the_rule_sees_a_direct_write_and_skips_comments() {
        let text = "// fs::write(x)\nfn f() {\n    std::fs::remove_dir_all(&p)?;\n}\n#[cfg(test)]\nfs::write(a)\n";
        assert_eq!(direct_writes(text), ["std::fs::remove_dir_all(&p)?;"]);
    }
}
