//! `cargo xtask bench-peers`: the Rust stacks against their Python peers on
//! this machine, in one run.
//!
//! * Simulation: `host-harness bench env` against gym-aloha 0.1.5 on
//!   dm_control 1.0.50 and the same MuJoCo 3.17.0 (gym-aloha pins
//!   `mujoco<3.9`, so it is installed with `--no-deps`), replaying the same
//!   demonstration (`xtask/peers/env_bench.py`).
//! * ACT: `host-harness bench act` (tch) against the same network in
//!   PyTorch eager on the same libtorch 2.13 (`xtask/peers/act_bench.py`;
//!   it refuses to run when its parameter count differs).
//!
//! This machine's speed drifts by tens of percent within minutes, so one
//! run of each side, one after the other, says little. The simulators run
//! in interleaved rounds instead (Rust first in even rounds, the peer first
//! in odd ones), each measure reported as its median over the rounds. The
//! two ACTs serve single repetitions (`bench act --serve`,
//! `act_bench.py --serve`) and alternate repetition by repetition (A B,
//! B A, ...; four times the pairs for measures under 100 ms), each measure
//! reported as its median repetition. Every round's or pair's own ratio is
//! kept beside the medians.
//!
//! host-harness keeps freed memory for reuse (`host-harness/src/malloc.rs`);
//! the PyTorch peer runs with glibc's defaults, as a user runs it, unless
//! `--peer-malloc retained` gives it the same settings.
//!
//! The Python side lives in a throwaway venv, `target/peers-venv`. Writes
//! this run's rounds to `target/peers/` (emptied first) and the medians to
//! `results/bench/{env,env_peers,act,act_peers,peers}.json`, which it
//! regenerates; peers.json keeps the LeRobot races' summaries.

use std::path::Path;
use std::process::Command;

use anyhow::{bail, ensure, Context, Result};
use guarded_io::child::dies_with_parent;
use guarded_io::input::read_json;
use serde_json::{json, Value};

use crate::outputs::{fresh_folder, owned_file, result_file};
use crate::server::Server;

/// What the venv holds; pip installs the first group with dependencies.
const REQUIREMENTS: &[&str] = &["mujoco==3.17.0", "dm_control==1.0.50", "gymnasium==1.4.0", "torch==2.13.0"];
/// Installed without dependencies (gym-aloha's pins would pull an old MuJoCo).
const NO_DEPS: &[&str] = &["gym-aloha==0.1.5"];

/// Creates the venv and installs the peers unless its stamp says it is done.
fn ensure_venv(venv: &Path) -> Result<()> {
    let stamp = venv.join("peers-installed.txt");
    let want = format!("{REQUIREMENTS:?} {NO_DEPS:?}");
    if std::fs::read_to_string(&stamp).is_ok_and(|s| s == want) {
        return Ok(());
    }
    println!("bench-peers: creating {} (downloads torch with its CUDA wheels: several GB)", venv.display());
    run(Command::new("python3").args(["-m", "venv"]).arg(venv), "python3 -m venv")?;
    let pip = venv.join("bin").join("pip");
    run(Command::new(&pip).args(["install", "-q"]).args(REQUIREMENTS), "pip install")?;
    run(Command::new(&pip).args(["install", "-q", "--no-deps"]).args(NO_DEPS), "pip install --no-deps")?;
    owned_file(&stamp, want.as_bytes())
}

/// Runs `cmd`, failing with `what` when it cannot start or exits non-zero.
pub fn run(cmd: &mut Command, what: &str) -> Result<()> {
    let status = cmd.status().with_context(|| format!("cannot start {what}"))?;
    if !status.success() {
        bail!("{what} failed ({status})");
    }
    Ok(())
}

/// `rust[key] / peer[key]` for the rows of `rust` and `peer` with the same
/// `id` field. Where both rows also hold every repetition (`{key}_reps`,
/// taken in pairs), the pairs' ratios go in `{key}_ratio_rounds`.
fn ratios(rust: &Value, peer: &Value, rows: &str, id: &str, keys: &[&str]) -> Vec<Value> {
    let empty = Vec::new();
    let peer_rows = peer[rows].as_array().unwrap_or(&empty);
    let reps = |row: &Value, key: &str| -> Option<Vec<f64>> {
        row[format!("{key}_reps")].as_array().map(|a| a.iter().filter_map(Value::as_f64).collect())
    };
    let mut out = Vec::new();
    for r in rust[rows].as_array().unwrap_or(&empty) {
        let Some(p) = peer_rows.iter().find(|p| p[id] == r[id]) else { continue };
        let mut row = serde_json::Map::new();
        row.insert(id.into(), r[id].clone());
        for key in keys {
            if let (Some(a), Some(b)) = (r[*key].as_f64(), p[*key].as_f64()) {
                row.insert(format!("{key}_rust"), json!(a));
                row.insert(format!("{key}_peer"), json!(b));
                row.insert(format!("{key}_ratio"), json!(a / b));
            }
            if let (Some(a), Some(b)) = (reps(r, key), reps(p, key)) {
                let pairs: Vec<f64> = a.iter().zip(&b).map(|(a, b)| a / b).collect();
                row.insert(format!("{key}_ratio_rounds"), json!(pairs));
            }
        }
        out.push(Value::Object(row));
    }
    out
}

/// glibc settings that make the PyTorch peer keep freed memory, as
/// host-harness does for itself (`host-harness/src/malloc.rs`).
const RETAINED_MALLOC_TUNABLES: &str =
    "glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold=1099511627776:glibc.malloc.arena_max=1";

/// How `bench-peers` runs: `--rounds N` (default 5) rounds of the
/// simulators, `--reps N` (default 10) pairs of ACT repetitions per measure
/// (4x for measures under 100 ms),
/// `--pause-ms N` (default 300) between two ACT repetitions, and
/// `--peer-malloc system|retained` (default system: PyTorch as a user runs
/// it; retained gives it host-harness's malloc settings).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeersOptions {
    /// Simulation rounds; each runs both simulators once.
    pub rounds: usize,
    /// Pairs of ACT repetitions per measure (`bench act --serve --reps`
    /// caps the paper-size training step's at 5).
    pub reps: usize,
    /// Idle time between two ACT repetitions, so that the OpenMP threads of
    /// the side that just ran stop spinning before the other side starts.
    pub pause_ms: u64,
    /// Whether the PyTorch peer runs with host-harness's malloc settings
    /// (through `GLIBC_TUNABLES`).
    pub peer_retains_memory: bool,
}

impl PeersOptions {
    /// Parses `[--rounds N] [--reps N] [--pause-ms N] [--peer-malloc system|retained]`.
    pub fn parse(args: &[String]) -> Result<Self> {
        let mut o = PeersOptions { rounds: 5, reps: 10, pause_ms: 300, peer_retains_memory: false };
        let mut it = args.iter();
        while let Some(arg) = it.next() {
            let mut number = |name: &str| -> Result<usize> {
                let v = it.next().with_context(|| format!("{name} needs a number"))?;
                let n: usize = v.parse().with_context(|| format!("{name} {v}: not a whole number"))?;
                ensure!(n >= 1, "{name} must be at least 1");
                Ok(n)
            };
            match arg.as_str() {
                "--rounds" => o.rounds = number("--rounds")?,
                "--reps" => o.reps = number("--reps")?,
                "--pause-ms" => o.pause_ms = number("--pause-ms")? as u64,
                "--peer-malloc" => {
                    o.peer_retains_memory = match it.next().map(String::as_str) {
                        Some("system") => false,
                        Some("retained") => true,
                        other => bail!("--peer-malloc takes system or retained, got {other:?}"),
                    }
                }
                other => bail!(
                    "unknown option {other}; usage: cargo xtask bench-peers [--rounds N] [--reps N] [--pause-ms N] \
                     [--peer-malloc system|retained]"
                ),
            }
        }
        Ok(o)
    }
}

/// The middle value (mean of the two middle ones for an even count).
pub(crate) fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => v[n / 2],
        _ => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// One document from several rounds of the same bench: the first round's,
/// with each measurement in `keys` replaced by its median over the rounds
/// and every round's value kept beside it as `{key}_rounds`.
fn median_of_rounds(docs: &[Value], rows: &str, id: &str, keys: &[&str]) -> Value {
    let mut merged = docs.first().cloned().unwrap_or(Value::Null);
    let Some(out_rows) = merged[rows].as_array_mut() else { return merged };
    for row in out_rows {
        for key in keys {
            let values: Vec<f64> = docs
                .iter()
                .filter_map(|d| d[rows].as_array()?.iter().find(|r| r[id] == row[id])?[*key].as_f64())
                .collect();
            if values.len() == docs.len() {
                row[*key] = json!(median(&values));
                row[format!("{key}_rounds")] = json!(values);
            }
        }
    }
    merged["rounds"] = json!(docs.len());
    merged
}

/// [`ratios`] of the medians, with each round's own ratio (the two sides of
/// one round ran back to back) as `{key}_ratio_rounds`.
fn paired_ratios(rust: &[Value], peer: &[Value], rows: &str, id: &str, keys: &[&str]) -> Vec<Value> {
    let mut out =
        ratios(&median_of_rounds(rust, rows, id, keys), &median_of_rounds(peer, rows, id, keys), rows, id, keys);
    let per_round: Vec<Vec<Value>> = rust.iter().zip(peer).map(|(r, p)| ratios(r, p, rows, id, keys)).collect();
    for row in &mut out {
        for key in keys {
            let name = format!("{key}_ratio");
            let values: Vec<f64> =
                per_round.iter().filter_map(|round| round.iter().find(|r| r[id] == row[id])?[&name].as_f64()).collect();
            row[format!("{name}_rounds")] = json!(values);
        }
    }
    out
}

/// Prints each row of `rows` (from [`paired_ratios`]): its `id`, then per
/// key the two sides' medians (named by `sides`), their ratio, and the
/// ratios of the single rounds.
fn print_rows(rows: &Value, id: &str, keys: &[&str], sides: (&str, &str)) {
    let value = |row: &Value, key: String| row[key].as_f64().unwrap_or(f64::NAN);
    for row in rows.as_array().into_iter().flatten() {
        println!("bench-peers: {id} {}", row[id]);
        for key in keys {
            let rounds: Vec<String> = row[format!("{key}_ratio_rounds")]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(Value::as_f64)
                .map(|r| format!("{r:.2}"))
                .collect();
            println!(
                "  {key}: {} {:.1}, {} {:.1} (medians), ratio {:.2}; rounds {}",
                sides.0,
                value(row, format!("{key}_rust")),
                sides.1,
                value(row, format!("{key}_peer")),
                value(row, format!("{key}_ratio")),
                rounds.join(" ")
            );
        }
    }
}

/// Warm-ups under this many milliseconds on both sides mark a cheap measure.
const CHEAP_MS: f64 = 100.0;
/// Cheap measures get this many times the pairs: their single pairs spread
/// the most (0.07 to 4.9 at the smoke size), and more of them cost little.
const CHEAP_FACTOR: usize = 4;

/// Pairs for a measure of `reps` pairs whose warm-ups took `warm_a` and
/// `warm_b` milliseconds.
fn pair_count(reps: usize, warm_a: f64, warm_b: f64) -> usize {
    if warm_a < CHEAP_MS && warm_b < CHEAP_MS {
        reps * CHEAP_FACTOR
    } else {
        reps
    }
}

/// Repetitions of each side, alternating A B, B A, A B, ... after one
/// warm-up of each; `reps` gets the two warm-ups' milliseconds and says how
/// many pairs; `pause` runs between any two repetitions.
pub(crate) fn interleaved(
    reps: impl FnOnce(f64, f64) -> usize,
    mut a: impl FnMut() -> Result<f64>,
    mut b: impl FnMut() -> Result<f64>,
    mut pause: impl FnMut(),
) -> Result<(Vec<f64>, Vec<f64>)> {
    let warm_a = a()?;
    pause();
    let warm_b = b()?;
    let reps = reps(warm_a, warm_b);
    let (mut times_a, mut times_b) = (Vec::with_capacity(reps), Vec::with_capacity(reps));
    for rep in 0..reps {
        pause();
        if rep % 2 == 0 {
            times_a.push(a()?);
            pause();
            times_b.push(b()?);
        } else {
            times_b.push(b()?);
            pause();
            times_a.push(a()?);
        }
    }
    Ok((times_a, times_b))
}

/// ACT in tch against PyTorch eager, repetition by repetition: returns the
/// act.json and act_peers.json documents (medians, with every repetition as
/// `{key}_reps`).
fn act_interleaved(
    scratch: &Path,
    python: &Path,
    root: &Path,
    options: PeersOptions,
    serve_cmd: impl Fn(&[String]) -> Command,
) -> Result<(Value, Value)> {
    let reps = options.reps;
    // Native numerics at two threads, as the PyTorch peer runs.
    let args: Vec<String> = ["--numerics", "native", "--threads", "2", "bench", "act", "--serve", "--reps"]
        .iter()
        .map(|s| s.to_string())
        .chain([reps.to_string()])
        .collect();
    println!("bench-peers: ACT, building every preset on both sides (host-harness {})", args.join(" "));
    let mut rust = Server::spawn("host-harness bench act --serve", serve_cmd(&args))?;
    let mut rust_doc: Value =
        serde_json::from_str(&rust.read_line()?).context("the shapes line of bench act --serve")?;
    let shapes = scratch.join("act_shapes.json");
    owned_file(&shapes, (serde_json::to_string_pretty(&rust_doc)? + "\n").as_bytes())?;
    let mut cmd = Command::new(python);
    cmd.arg(root.join("xtask/peers/act_bench.py")).arg("--serve").arg(&shapes);
    if options.peer_retains_memory {
        cmd.env("GLIBC_TUNABLES", RETAINED_MALLOC_TUNABLES);
    }
    let mut peer = Server::spawn("act_bench.py --serve", cmd)?;
    let ready = peer.read_line()?;
    let words: Vec<String> = ready.split_whitespace().map(str::to_string).collect();
    ensure!(words.len() == 3 && words[0] == "ready", "act_bench.py --serve said {ready:?}, not ready");
    // The side that just finished keeps its OpenMP threads spinning for a
    // while; let them go to sleep before the other side starts.
    let pause = || std::thread::sleep(std::time::Duration::from_millis(options.pause_ms));
    let mut peer_rows = Vec::new();
    for row in rust_doc["presets"].as_array_mut().context("no presets in the shapes line")? {
        let preset = row["preset"].as_str().context("a preset without a name")?.to_string();
        let mut peer_row =
            json!({"preset": preset, "parameters": row["parameters"], "train_batch_size": row["train_batch_size"]});
        for (measure, key) in
            [("infer1", "inference_batch1_ms"), ("infer8", "inference_batch8_ms"), ("train", "train_step_ms")]
        {
            let n = if measure == "train" { row["train_reps"].as_u64().map_or(reps, |n| n as usize) } else { reps };
            let count = |wa, wb| pair_count(n, wa, wb);
            let (a, b) =
                interleaved(count, || rust.time_ms(&preset, measure), || peer.time_ms(&preset, measure), pause)?;
            println!(
                "bench-peers: {preset} {key}: tch {:.1}, PyTorch {:.1} (medians of {})",
                median(&a),
                median(&b),
                a.len()
            );
            row[key] = json!(median(&a));
            row[format!("{key}_reps")] = json!(a);
            peer_row[key] = json!(median(&b));
            peer_row[format!("{key}_reps")] = json!(b);
        }
        peer_rows.push(peer_row);
    }
    rust.quit()?;
    peer.quit()?;
    rust_doc["pairing"] =
        json!("repetitions alternate with the PyTorch peer's (A B, B A, ...); each value is the median repetition");
    let peer_doc = json!({"torch": words[1], "threads": words[2].parse::<i64>().ok(), "presets": peer_rows});
    Ok((rust_doc, peer_doc))
}

/// Runs the comparison (see the module docs).
pub fn bench_peers(
    root: &Path,
    options: PeersOptions,
    harness: impl Fn(&[String]) -> Result<()>,
    serve_cmd: impl Fn(&[String]) -> Command,
) -> Result<()> {
    // Checked and locked before any work: the command regenerates these.
    let bench = root.join("results").join("bench");
    let open = |name: &str| result_file(&bench.join(name));
    let (env_out, env_peers_out, act_out, act_peers_out, peers_out) =
        (open("env.json")?, open("env_peers.json")?, open("act.json")?, open("act_peers.json")?, open("peers.json")?);
    let old_report = read_report(peers_out.path())?;
    let venv = root.join("target").join("peers-venv");
    ensure_venv(&venv)?;
    let python = venv.join("bin").join("python");
    let scratch = root.join("target").join("peers");
    // This run's rounds only: a stale round of an earlier run is never read.
    let _scratch = fresh_folder(&scratch)?;
    let episodes = scratch.join("episodes.json");
    let s = |p: &Path| p.display().to_string();
    let file = |side: &str, round: usize| scratch.join(format!("{side}.round{round}.json"));

    let rust_env = |round: usize| {
        let mut args: Vec<String> = vec!["bench".into(), "env".into(), "--out".into(), s(&file("env", round))];
        if round == 0 {
            args.extend(["--actions-out".into(), s(&episodes)]);
        }
        harness(&args)
    };
    let peer_env = |round: usize| {
        run(
            dies_with_parent(&mut Command::new(&python))
                .arg(root.join("xtask/peers/env_bench.py"))
                .arg(&episodes)
                .arg(file("env_peers", round))
                .env("MUJOCO_GL", "egl"),
            "env_bench.py",
        )
    };
    // Round 0 also writes the replayed episodes, so the Rust side goes
    // first there; later rounds alternate (B A, A B, ...) so that a drift in
    // the machine's speed hits both sides.
    for round in 0..options.rounds {
        println!("bench-peers: simulation, round {} of {}", round + 1, options.rounds);
        if round % 2 == 0 {
            rust_env(round)?;
            peer_env(round)?;
        } else {
            peer_env(round)?;
            rust_env(round)?;
        }
    }
    let (act_rust, act_peer) = act_interleaved(&scratch, &python, root, options, serve_cmd)?;

    let env_keys = [
        "physics_only_control_steps_per_s",
        "render_top_every_step_120x160_control_steps_per_s",
        "render_top_every_step_480x640_control_steps_per_s",
        "render_top_every_step_480x640_shadows_msaa4_control_steps_per_s",
    ];
    let act_keys = ["inference_batch1_ms", "inference_batch8_ms", "train_step_ms"];
    let read_rounds = |side: &str| -> Result<Vec<Value>> {
        (0..options.rounds).map(|r| read_json(&file(side, r), "a bench env report")).collect()
    };
    let (env_rust, env_peer) = (read_rounds("env")?, read_rounds("env_peers")?);
    env_out.write_json(&median_of_rounds(&env_rust, "tasks", "task", &env_keys))?;
    env_peers_out.write_json(&median_of_rounds(&env_peer, "tasks", "task", &env_keys))?;
    act_out.write_json(&act_rust)?;
    act_peers_out.write_json(&act_peer)?;
    let act = ratios(&act_rust, &act_peer, "presets", "preset", &act_keys);
    let mut report = json!({
        "note": "Same machine, one run. env: interleaved rounds of the two simulators (Rust first in even rounds, the peer first in odd ones); each value is the median over the rounds, *_ratio_rounds the single rounds' ratios; ratios are Rust rate / gym-aloha rate (higher is better for Rust; goal physics >= 2, rendering >= 1). act: both sides serve single repetitions and alternate repetition by repetition (A B, B A, ...; 4x the pairs for measures whose warm-ups took under 100 ms on both sides); each value is the median repetition, *_ratio_rounds the ratios of the pairs of repetitions; ratios are tch time / PyTorch-eager time (lower is better for Rust; goal <= 1).",
        "rounds": options.rounds,
        "act_reps": options.reps,
        "act_pause_ms": options.pause_ms,
        "act_malloc": {
            "tch": act_rust["malloc"],
            "pytorch": if options.peer_retains_memory { RETAINED_MALLOC_TUNABLES } else { "system" },
        },
        "env": paired_ratios(&env_rust, &env_peer, "tasks", "task", &env_keys),
        "act": act,
    });
    // The LeRobot races' summaries are theirs to replace (lerobot.rs).
    for key in crate::lerobot::RACE_KEYS {
        if let Some(summary) = old_report.get(key) {
            report[key] = summary.clone();
        }
    }
    peers_out.write_json(&report)?;
    print_rows(&report["env"], "task", &env_keys, ("rust", "gym-aloha"));
    print_rows(&report["act"], "preset", &act_keys, ("tch", "PyTorch"));
    println!("bench-peers: wrote {}", peers_out.path().display());
    Ok(())
}

/// The report `path` (results/bench/peers.json) as it stands, or an empty
/// object where there is none yet.
///
/// # Errors
/// It is not JSON, or repeats a key.
pub(crate) fn read_report(path: &Path) -> Result<Value> {
    if !path.exists() {
        return Ok(json!({}));
    }
    let report: Value = read_json(path, "bench-peers's report (a JSON object)")?;
    ensure!(report.is_object(), "{} is not bench-peers's report: it is not a JSON object", path.display());
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc(values: &[(&str, f64)]) -> Value {
        json!({"threads": 2, "presets": values.iter().map(|(p, v)| json!({"preset": p, "t_ms": v, "other": 1})).collect::<Vec<_>>()})
    }

    #[test]
    fn median_handles_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn rounds_merge_to_medians_and_keep_every_value() {
        let docs = [doc(&[("a", 10.0), ("b", 1.0)]), doc(&[("a", 30.0), ("b", 2.0)]), doc(&[("a", 20.0), ("b", 9.0)])];
        let merged = median_of_rounds(&docs, "presets", "preset", &["t_ms"]);
        assert_eq!(merged["rounds"], 3);
        assert_eq!(merged["threads"], 2);
        assert_eq!(merged["presets"][0]["t_ms"], 20.0);
        assert_eq!(merged["presets"][0]["t_ms_rounds"], json!([10.0, 30.0, 20.0]));
        assert_eq!(merged["presets"][1]["t_ms"], 2.0);
        assert_eq!(merged["presets"][1]["other"], 1);
    }

    #[test]
    fn paired_ratios_are_per_round_and_of_medians() {
        let rust = [doc(&[("a", 10.0)]), doc(&[("a", 40.0)]), doc(&[("a", 12.0)])];
        let peer = [doc(&[("a", 20.0)]), doc(&[("a", 40.0)]), doc(&[("a", 10.0)])];
        let rows = paired_ratios(&rust, &peer, "presets", "preset", &["t_ms"]);
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0]["t_ms_rust"], 12.0);
        assert_eq!(rows[0]["t_ms_peer"], 20.0);
        assert_eq!(rows[0]["t_ms_ratio"], 0.6);
        assert_eq!(rows[0]["t_ms_ratio_rounds"], json!([0.5, 1.0, 1.2]));
    }

    #[test]
    fn ratios_pair_the_repetitions_where_both_sides_hold_them() {
        let rust = json!({"presets": [{"preset": "a", "t_ms": 3.0, "t_ms_reps": [2.0, 3.0, 9.0]}]});
        let peer = json!({"presets": [{"preset": "a", "t_ms": 4.0, "t_ms_reps": [4.0, 3.0, 4.5]}]});
        let rows = ratios(&rust, &peer, "presets", "preset", &["t_ms"]);
        assert_eq!(rows[0]["t_ms_ratio"], 0.75);
        assert_eq!(rows[0]["t_ms_ratio_rounds"], json!([0.5, 1.0, 2.0]));
        let rows = ratios(&doc(&[("a", 1.0)]), &doc(&[("a", 2.0)]), "presets", "preset", &["t_ms"]);
        assert!(rows[0].get("t_ms_ratio_rounds").is_none());
    }

    #[test]
    fn repetitions_alternate_after_a_warm_up_of_each() {
        use std::cell::RefCell;
        let order = RefCell::new(String::new());
        let record = |c: char, t: f64| {
            order.borrow_mut().push(c);
            Ok(t)
        };
        let count = |wa, wb| {
            assert_eq!((wa, wb), (1.0, 2.0), "the warm-ups' times");
            4
        };
        let (a, b) =
            interleaved(count, || record('a', 1.0), || record('b', 2.0), || order.borrow_mut().push('.')).unwrap();
        assert_eq!(order.into_inner(), "a.b.a.b.b.a.a.b.b.a");
        assert_eq!((a, b), (vec![1.0; 4], vec![2.0; 4]));
    }

    #[test]
    fn cheap_measures_get_more_pairs() {
        assert_eq!(pair_count(10, 17.0, 26.0), 40);
        assert_eq!(pair_count(10, 17.0, 150.0), 10, "cheap on one side only");
        assert_eq!(pair_count(5, 8000.0, 9000.0), 5);
    }

    #[test]
    fn options_parse_and_reject_bad_input() {
        let args = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(
            PeersOptions::parse(&[]).unwrap(),
            PeersOptions { rounds: 5, reps: 10, pause_ms: 300, peer_retains_memory: false }
        );
        assert!(PeersOptions::parse(&args(&["--peer-malloc", "retained"])).unwrap().peer_retains_memory);
        assert!(!PeersOptions::parse(&args(&["--peer-malloc", "system"])).unwrap().peer_retains_memory);
        assert!(PeersOptions::parse(&args(&["--peer-malloc", "mimalloc"])).is_err());
        assert_eq!(PeersOptions::parse(&args(&["--pause-ms", "50"])).unwrap().pause_ms, 50);
        assert_eq!(PeersOptions::parse(&args(&["--rounds", "3"])).unwrap().rounds, 3);
        assert!(PeersOptions::parse(&args(&["--rounds", "0"])).is_err());
        assert!(PeersOptions::parse(&args(&["--reps"])).is_err());
        assert!(PeersOptions::parse(&args(&["--speed", "1"])).is_err());
    }
}
