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
//! * `flash-image --weights FILE.ksel --out FILE.bin`: the binary one would
//!   flash (firmware at 0, selector image at its slot).
//! * `fw-report`: measure the firmware; writes `results/firmware.{json,md}`.
//! * `manifest`: hash every file under `weights/` into `weights/manifest.json`.
//! * `bench-peers`: the simulation and ACT against gym-aloha and PyTorch
//!   eager on this machine (see `peers.rs`).
//! * `render-reference`: gym-aloha's frames for the renderer test (see `render.rs`).
//! * `bench-numerics [--reps N]`: ACT's inference, portable against native
//!   numerics, interleaved (see `peers.rs`).
//! * `numerics-check [--cpus A,B]`: the golden episodes under emulated CPUs,
//!   portable against native numerics (see `numerics.rs`).

mod firmware;
mod lerobot;
mod peers;
mod numerics;
mod pins;
mod render;
mod setup;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{bail, Context, Result};

const USAGE: &str = "usage: cargo xtask <setup | test | run [--task T|all] [--episodes N] [--te-episodes N] [--from-scratch --preset smoke|cpu] | fuzz [SECONDS] | firmware | flash-image --weights W.ksel --out F.bin | fw-report | manifest | render-reference | numerics-check [--cpus A,B] [--out F] | bench-numerics [--reps N] [--presets A,B] | lerobot-fixtures | bench-peers --lerobot-eval [--episodes N] [--lerobot-episodes N] | bench-peers [--rounds N] [--reps N] [--pause-ms N] [--peer-malloc system|retained]>";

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
        Some("run") => run(&root, &args[1..]),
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
            peers::bench_numerics(&root, reps, &presets)
        }
        Some("lerobot-fixtures") => {
            setup::run(&root)?;
            lerobot::fixtures(&root)
        }
        Some("bench-peers") if args.iter().any(|a| a == "--lerobot-eval") => {
            let number = |flag: &str, default: usize| -> Result<usize> {
                match args.iter().position(|a| a == flag) {
                    None => Ok(default),
                    Some(i) => {
                        args.get(i + 1).and_then(|v| v.parse().ok()).with_context(|| format!("{flag} needs a number"))
                    }
                }
            };
            let (rust, peer) = (number("--episodes", 10)?, number("--lerobot-episodes", 2)?);
            setup::run(&root)?;
            lerobot::bench_eval(&root, rust, peer)
        }
        Some("bench-peers") => {
            let options = peers::PeersOptions::parse(&args[1..])?;
            setup::run(&root)?;
            peers::bench_peers(&root, options, harness, harness_cmd)?;
            // The same LeRobot ACT under LeRobot's eval and host-harness eval.
            lerobot::bench_eval(&root, 10, 2)
        }
        Some("fw-report") => {
            setup::run(&root)?;
            firmware::build_for_children(&root)?;
            mcu_tool(&["report", "--out", "results/firmware.json"])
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
        // The firmware's hardware-free executor, built for the host (run from
        // the root so firmware-sim/.cargo/config.toml's thumbv7em target is not used).
        (
            "firmware executor on the host",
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
    let mut cmd = cargo();
    cmd.args([
        "run",
        "--quiet",
        "--release",
        "-p",
        "selector-core",
        "--features",
        "std",
        "--example",
        "fuzz_decode",
        "--",
    ])
    .arg(format!("{seconds}"));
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
    let mut cmd = cargo();
    cmd.args(["run", "--quiet", "--release", "-p", "host-harness", "--bin", "mcu", "--"]).args(args);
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
    let mut cmd = cargo();
    cmd.args(["run", "--quiet", "--release", "-p", "host-harness", "--"]).args(args);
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

/// Options of `cargo xtask run`.
struct RunOptions {
    from_scratch: bool,
    preset: String,
    task: String,
    /// Episodes per policy of the main job (the MCU set is a tenth of it).
    episodes: usize,
    /// Episodes of temporal ensembling in the main job (0: none).
    te_episodes: usize,
    /// An ACT checkpoint (for example from `import-lerobot`) the pipeline
    /// starts from instead of recording demonstrations and training ACT.
    act: Option<String>,
}

/// The four task ids, for `--task all`.
const TASKS: [&str; 4] =
    ["sim_transfer_cube_scripted", "sim_transfer_cube_human", "sim_insertion_scripted", "sim_insertion_human"];

fn parse_run(args: &[String]) -> Result<RunOptions> {
    let mut o = RunOptions {
        from_scratch: false,
        preset: "smoke".into(),
        // The task where the selector's effect is visible (see the README).
        task: "sim_transfer_cube_human".into(),
        episodes: 50,
        te_episodes: 10,
        act: None,
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--from-scratch" => o.from_scratch = true,
            "--act" => {
                let dir = it.next().context("--act needs an ACT checkpoint folder")?;
                let dir = std::fs::canonicalize(dir).with_context(|| format!("--act {dir}: no such folder"))?;
                o.act = Some(dir.display().to_string());
            }
            "--preset" => o.preset = it.next().context("--preset needs smoke or cpu")?.clone(),
            "--task" => o.task = it.next().context("--task needs a task id or all")?.clone(),
            "--episodes" => {
                o.episodes =
                    it.next().context("--episodes needs a number")?.parse().context("--episodes needs a number")?
            }
            "--te-episodes" => {
                o.te_episodes = it
                    .next()
                    .context("--te-episodes needs a number")?
                    .parse()
                    .context("--te-episodes needs a number")?
            }
            other => {
                bail!("unknown option {other}; usage: cargo xtask run [--from-scratch --preset smoke|cpu] [--act DIR] [--task T|all] [--episodes N] [--te-episodes N]")
            }
        }
    }
    if !["smoke", "cpu"].contains(&o.preset.as_str()) {
        bail!("--preset must be smoke or cpu");
    }
    // The shipped selectors read the shipped ACT's features: another ACT
    // needs its own selector, so --act runs the pipeline.
    if o.act.is_some() {
        if o.task == "all" {
            bail!("--act takes one --task (the one its ACT was trained for)");
        }
        o.from_scratch = true;
    }
    Ok(o)
}

/// The whole pipeline for one task: record demonstrations, train ACT, train
/// the selector, export f32 and q8 images and a flash image, evaluate vanilla
/// ACT against the adaptive selector on the host and with the MCU in the loop.
fn pipeline(root: &Path, o: &RunOptions) -> Result<()> {
    let s = |x: &str| x.to_string();
    let work = root.join("target").join("pipeline").join(&o.preset).join(&o.task);
    // A fresh scratch folder each run: the commands refuse to overwrite results.
    if work.exists() {
        std::fs::remove_dir_all(&work).with_context(|| format!("cannot clear {}", work.display()))?;
    }
    let p = |name: &str| work.join(name).display().to_string();
    let smoke = o.preset == "smoke";
    // Smoke: a few tiny episodes; cpu: 200 demonstrations (the CPU preset's
    // backbone trains from scratch; see presets/act/cpu.toml) and the cpu presets.
    let (demos, height, width) = if smoke { ("4", "48", "64") } else { ("200", "120", "160") };
    let (eval_eps, mcu_eps) = if smoke { ("4", "2") } else { ("200", "50") };
    let act = match &o.act {
        // A given ACT (imported from LeRobot, say): no demonstrations, no ACT training.
        Some(act) => act.clone(),
        None => {
            harness(&[
                s("record"),
                s("--task"),
                o.task.clone(),
                s("--episodes"),
                s(demos),
                s("--out"),
                p("data"),
                s("--height"),
                s(height),
                s("--width"),
                s(width),
            ])?;
            harness(&[
                s("train-act"),
                s("--task"),
                o.task.clone(),
                s("--preset"),
                o.preset.clone(),
                s("--data"),
                p("data"),
                s("--out"),
                p("act"),
            ])?;
            p("act/best")
        }
    };
    harness(&[
        s("train-selector"),
        s("--task"),
        o.task.clone(),
        s("--act"),
        act.clone(),
        s("--out"),
        p("selector"),
        s("--preset"),
        o.preset.clone(),
    ])?;
    harness(&[
        s("export"),
        s("--selector"),
        p("selector"),
        s("--format"),
        s("f32"),
        s("--out"),
        p("selector.f32.ksel"),
    ])?;
    harness(&[s("export"), s("--selector"), p("selector"), s("--format"), s("q8"), s("--out"), p("selector.q8.ksel")])?;
    mcu_tool(&["flash-image", "--weights", &p("selector.f32.ksel"), "--out", &p("flash.f32.bin")])?;
    let out = p("eval.json");
    let policies = format!(
        "fixed_k100,temporal_ensemble,adaptive_f32={},adaptive_q8={}",
        p("selector.f32.ksel"),
        p("selector.q8.ksel")
    );
    harness(&[
        s("eval"),
        s("--task"),
        o.task.clone(),
        s("--act"),
        act.clone(),
        s("--policies"),
        policies,
        s("--episodes"),
        s(eval_eps),
        s("--out"),
        out.clone(),
    ])?;
    harness(&[
        s("eval"),
        s("--task"),
        o.task.clone(),
        s("--act"),
        act,
        s("--policies"),
        format!("adaptive_mcu={}", p("flash.f32.bin")),
        s("--episodes"),
        s(mcu_eps),
        s("--out"),
        out.clone(),
    ])?;
    println!("xtask run: pipeline done; results in {out}");
    Ok(())
}

fn run(root: &Path, args: &[String]) -> Result<()> {
    let options = parse_run(args)?;
    setup::run(root)?;
    firmware::build_for_children(root)?;
    if options.from_scratch {
        return pipeline(root, &options);
    }
    verify_manifest(root)?;
    main_job(root, &options)
}

/// Checks every shipped file under `weights/` against `weights/manifest.json`.
///
/// # Errors
/// Names each file that is missing, unlisted, or whose size or hash differs.
fn verify_manifest(root: &Path) -> Result<()> {
    let path = root.join("weights").join("manifest.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let committed: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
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

/// The main job on the shipped weights: per task, vanilla ACT against the
/// adaptive selector (f32 and q8 on the host), a short MCU-in-the-loop set,
/// then the table and the plots, all under target/run/.
fn main_job(root: &Path, o: &RunOptions) -> Result<()> {
    let s = |x: &str| x.to_string();
    let tasks: Vec<&str> = if o.task == "all" { TASKS.to_vec() } else { vec![o.task.as_str()] };
    let out_root = root.join("target").join("run");
    let mut ran = Vec::new();
    for task in tasks {
        let act = root.join("weights").join("act").join(task);
        let f32_image = root.join("weights").join("selector").join(format!("{task}.f32.ksel"));
        let q8_image = root.join("weights").join("selector").join(format!("{task}.q8.ksel"));
        let missing: Vec<String> = [act.join("model.safetensors"), f32_image.clone(), q8_image.clone()]
            .iter()
            .filter(|p| !p.exists())
            .map(|p| p.strip_prefix(root).unwrap_or(p).display().to_string())
            .collect();
        if !missing.is_empty() {
            println!("xtask run: {task}: skipped, not shipped: {}", missing.join(", "));
            continue;
        }
        let dir = out_root.join(task);
        std::fs::create_dir_all(&dir)?;
        let eval = dir.join("eval.json");
        let _ = std::fs::remove_file(&eval); // a fresh comparison, not a merge into an old one
        let d = |p: &Path| p.display().to_string();
        // The ensembled selector, where one is shipped for the task.
        let te_image = root.join("weights").join("selector").join(format!("{task}.te.f32.ksel"));
        let mut policies = format!("fixed_k100,adaptive_f32={},adaptive_q8={}", d(&f32_image), d(&q8_image));
        if te_image.exists() {
            policies.push_str(&format!(",adaptive_te={}", d(&te_image)));
        }
        let eval_run = |policies: String, episodes: usize| {
            harness(&[
                s("eval"),
                s("--task"),
                s(task),
                s("--act"),
                d(&act),
                s("--policies"),
                policies,
                s("--episodes"),
                episodes.to_string(),
                s("--out"),
                d(&eval),
            ])
        };
        eval_run(policies, o.episodes)?;
        // Temporal ensembling queries ACT every step (about 12 s per episode
        // on 2 cores), so it runs on the first --te-episodes seeds only.
        if o.te_episodes > 0 {
            eval_run(s("temporal_ensemble"), o.te_episodes)?;
        }
        let flash = dir.join("flash.f32.bin");
        mcu_tool(&["flash-image", "--weights", &d(&f32_image), "--out", &d(&flash)])?;
        harness(&[
            s("eval"),
            s("--task"),
            s(task),
            s("--act"),
            d(&act),
            s("--policies"),
            format!("adaptive_mcu={}", d(&flash)),
            s("--episodes"),
            (o.episodes / 10).max(1).to_string(),
            s("--out"),
            d(&eval),
        ])?;
        ran.push(task);
    }
    if ran.is_empty() {
        bail!("no task has shipped ACT and selector weights (weights/act/<task>, weights/selector/<task>.{{f32,q8}}.ksel); `cargo xtask run --from-scratch --preset smoke` runs the whole pipeline on a tiny configuration");
    }
    let results = out_root.display().to_string();
    for task in &ran {
        print_comparison(&out_root.join(task).join("eval.json"))?;
    }
    harness(&[s("table"), s("--results"), results.clone()])?;
    harness(&[s("plot"), s("--results"), results.clone(), s("--out"), format!("{results}/plots")])?;
    println!("xtask run: done ({}); results and plots in {results}", ran.join(", "));
    Ok(())
}

/// Prints each policy of an eval file against temporal ensembling: success
/// with its episodes, ACT queries per episode, and the queries as a share of
/// TE's.
fn print_comparison(eval: &Path) -> Result<()> {
    let text = std::fs::read_to_string(eval).with_context(|| format!("cannot read {}", eval.display()))?;
    let doc: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", eval.display()))?;
    let policies = doc["policies"].as_object().with_context(|| format!("{}: no policies", eval.display()))?;
    let queries = |p: &serde_json::Value| p["mean_act_queries"].as_f64();
    let te = policies.get("temporal_ensemble").and_then(queries);
    println!("xtask run: {} against temporal ensembling", doc["task"].as_str().unwrap_or("?"));
    for (name, p) in policies {
        let field = |key: &str| {
            p[key].as_f64().with_context(|| format!("{}: policy {name} has no number {key}", eval.display()))
        };
        let (n, k, q) = (field("episodes")?, field("successes")?, field("mean_act_queries")?);
        let (lo, hi) = match p["wilson95"].as_array().map(Vec::as_slice) {
            Some([lo, hi]) => (lo.as_f64(), hi.as_f64()),
            _ => (None, None),
        };
        let (Some(lo), Some(hi)) = (lo, hi) else {
            bail!("{}: policy {name} has no wilson95 pair", eval.display());
        };
        let share = te.map_or(String::new(), |t| format!(", {:.1} % of TE's queries", 100.0 * q / t));
        println!(
            "  {name:>24}: {k}/{n} ({:.1} %, Wilson 95% [{:.1}, {:.1}]), {q:.1} ACT queries/episode{share}",
            100.0 * k / n.max(1.0),
            100.0 * lo,
            100.0 * hi
        );
    }
    Ok(())
}

/// The manifest of `weights/`: every shipped file (path, bytes, sha256),
/// sorted, and the hand-written `notes` object of the existing manifest
/// (what each file pairs with, how it was made, how it scored).
fn manifest_doc(root: &Path) -> Result<serde_json::Value> {
    use sha2::{Digest, Sha256};
    let weights = root.join("weights");
    let path = weights.join("manifest.json");
    let notes = match std::fs::read_to_string(&path) {
        Ok(text) => {
            let old: serde_json::Value =
                serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
            old.get("notes").cloned().unwrap_or_else(|| serde_json::json!({}))
        }
        Err(_) => serde_json::json!({}),
    };
    let mut files = Vec::new();
    let mut stack = vec![weights.clone()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).with_context(|| format!("reading {}", dir.display()))? {
            let p = entry?.path();
            if p.is_dir() {
                stack.push(p);
            } else if p != path && p.file_name().is_some_and(|n| n != "README.md") {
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
    Ok(serde_json::json!({ "files": rows, "notes": notes }))
}

/// Writes `weights/manifest.json` (see [`manifest_doc`]).
fn manifest(root: &Path) -> Result<()> {
    let path = root.join("weights").join("manifest.json");
    let doc = manifest_doc(root)?;
    std::fs::write(&path, serde_json::to_string_pretty(&doc)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    println!("manifest: {} files -> {}", doc["files"].as_array().map_or(0, Vec::len), path.display());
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
        std::fs::write(root.join("weights/act/model.safetensors"), b"weightz").unwrap();
        let err = super::verify_manifest(&root).unwrap_err().to_string();
        assert!(err.contains("weights/act/model.safetensors differs"), "{err}");
        std::fs::write(root.join("weights/extra.ksel"), b"x").unwrap();
        let err = super::verify_manifest(&root).unwrap_err().to_string();
        assert!(err.contains("weights/extra.ksel is not in the manifest"), "{err}");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
