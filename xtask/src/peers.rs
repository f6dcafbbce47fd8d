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
//! The Python side lives in a throwaway venv, `target/peers-venv`. Writes
//! `results/bench/{env,env_peers,act,act_peers,peers}.json`.

use std::path::Path;
use std::process::Command;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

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
    std::fs::write(&stamp, want)?;
    Ok(())
}

fn run(cmd: &mut Command, what: &str) -> Result<()> {
    let status = cmd.status().with_context(|| format!("cannot start {what}"))?;
    if !status.success() {
        bail!("{what} failed ({status})");
    }
    Ok(())
}

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))
}

/// `a[key] / b[key]` for the rows of `a` and `b` with the same `id` field.
fn ratios(rust: &Value, peer: &Value, rows: &str, id: &str, keys: &[&str], rust_over_peer: bool) -> Vec<Value> {
    let empty = Vec::new();
    let peer_rows = peer[rows].as_array().unwrap_or(&empty);
    let mut out = Vec::new();
    for r in rust[rows].as_array().unwrap_or(&empty) {
        let Some(p) = peer_rows.iter().find(|p| p[id] == r[id]) else { continue };
        let mut row = serde_json::Map::new();
        row.insert(id.into(), r[id].clone());
        for key in keys {
            if let (Some(a), Some(b)) = (r[*key].as_f64(), p[*key].as_f64()) {
                let ratio = if rust_over_peer { a / b } else { b / a };
                row.insert(format!("{key}_rust"), json!(a));
                row.insert(format!("{key}_peer"), json!(b));
                row.insert(format!("{key}_ratio"), json!(ratio));
            }
        }
        out.push(Value::Object(row));
    }
    out
}

/// Prints each row of `rows` (from [`ratios`]): its `id`, then per key the
/// two sides' values (named by `sides`) and their ratio.
fn print_rows(rows: &Value, id: &str, keys: &[&str], sides: (&str, &str)) {
    let value = |row: &Value, key: String| row[key].as_f64().unwrap_or(f64::NAN);
    for row in rows.as_array().into_iter().flatten() {
        println!("bench-peers: {id} {}", row[id]);
        for key in keys {
            println!(
                "  {key}: {} {:.1}, {} {:.1}, ratio {:.2}",
                sides.0,
                value(row, format!("{key}_rust")),
                sides.1,
                value(row, format!("{key}_peer")),
                value(row, format!("{key}_ratio"))
            );
        }
    }
}

/// Runs the comparison (see the module docs).
pub fn bench_peers(root: &Path, harness: impl Fn(&[String]) -> Result<()>) -> Result<()> {
    let venv = root.join("target").join("peers-venv");
    ensure_venv(&venv)?;
    let python = venv.join("bin").join("python");
    let bench = root.join("results").join("bench");
    let episodes = root.join("target").join("peers").join("episodes.json");
    let s = |p: &Path| p.display().to_string();

    harness(&[
        "bench".into(),
        "env".into(),
        "--out".into(),
        s(&bench.join("env.json")),
        "--actions-out".into(),
        s(&episodes),
    ])?;
    run(
        Command::new(&python)
            .arg(root.join("xtask/peers/env_bench.py"))
            .arg(&episodes)
            .arg(bench.join("env_peers.json"))
            .env("MUJOCO_GL", "egl"),
        "env_bench.py",
    )?;
    harness(&["bench".into(), "act".into(), "--out".into(), s(&bench.join("act.json"))])?;
    run(
        Command::new(&python)
            .arg(root.join("xtask/peers/act_bench.py"))
            .arg(bench.join("act.json"))
            .arg(bench.join("act_peers.json")),
        "act_bench.py",
    )?;

    let env_keys = [
        "physics_only_control_steps_per_s",
        "render_top_every_step_120x160_control_steps_per_s",
        "render_top_every_step_480x640_control_steps_per_s",
        "render_top_every_step_480x640_shadows_msaa4_control_steps_per_s",
    ];
    let act_keys = ["inference_batch1_ms", "inference_batch8_ms", "train_step_ms"];
    let env = ratios(
        &read_json(&bench.join("env.json"))?,
        &read_json(&bench.join("env_peers.json"))?,
        "tasks",
        "task",
        &env_keys,
        true,
    );
    let act = ratios(
        &read_json(&bench.join("act.json"))?,
        &read_json(&bench.join("act_peers.json"))?,
        "presets",
        "preset",
        &act_keys,
        true,
    );
    let report = json!({
        "note": "Same machine, same run. env ratios are Rust rate / gym-aloha rate (higher is better for Rust; goal physics >= 2, rendering >= 1). act ratios are tch time / PyTorch-eager time (lower is better for Rust; goal <= 1).",
        "env": env,
        "act": act,
    });
    let path = bench.join("peers.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")?;
    print_rows(&report["env"], "task", &env_keys, ("rust", "gym-aloha"));
    print_rows(&report["act"], "preset", &act_keys, ("tch", "PyTorch"));
    println!("bench-peers: wrote {}", path.display());
    Ok(())
}
