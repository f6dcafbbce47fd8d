//! `cargo xtask lerobot-plugin`: the `lerobot_policy_ksel` plugin under
//! `lerobot-eval`, against `host-harness eval`, on the same policy and
//! seeds (issue 45, part 2). It runs in LeRobot's venv
//! (`target/lerobot-venv`, lerobot 0.6.1 and torch 2.11: about 5 GB), with
//! the `ksel` wheel and the plugin installed into it, and writes
//! `results/lerobot/plugin_equivalence.json`.

use std::path::Path;
use std::process::Command;

use anyhow::{Context, Result};
use guarded_io::child::dies_with_parent;

use crate::lerobot::{ensure_eval_packages, ensure_venv};
use crate::outputs::result_file;
use crate::peers::run;

/// Prepares the venv: LeRobot, gym-aloha, the ksel wheel and the plugin.
pub fn prepare(root: &Path) -> Result<std::path::PathBuf> {
    let venv = ensure_venv(root)?;
    ensure_eval_packages(&venv)?;
    let wheel = crate::python::wheel(root)?;
    let pip = venv.join("bin/pip");
    run(Command::new(&pip).args(["install", "-q", "--no-deps", "--force-reinstall"]).arg(&wheel), "pip install ksel")?;
    run(
        Command::new(&pip)
            .args(["install", "-q", "--no-deps", "--no-build-isolation", "--force-reinstall"])
            .arg(root.join("python/lerobot_policy_ksel")),
        "pip install lerobot_policy_ksel",
    )?;
    Ok(venv)
}

/// The committed result.
const RESULT: &str = "results/lerobot/plugin_equivalence.json";

/// `cargo xtask lerobot-plugin [--prepare] [--episodes N]`: prepares the
/// venv, imports LeRobot's fixture ACT, trains a selector for it (one
/// smoke-preset PPO iteration: the comparison needs a real image, not a
/// good one), then runs both evaluations and writes [`RESULT`].
pub fn run_plugin(root: &Path, args: &[String]) -> Result<()> {
    let episodes = match args.iter().position(|a| a == "--episodes") {
        Some(i) => args.get(i + 1).and_then(|v| v.parse::<usize>().ok()).context("--episodes needs a number")?,
        None => 4,
    };
    let venv = prepare(root)?;
    if args.iter().any(|a| a == "--prepare") {
        println!("lerobot-plugin: {} is ready", venv.display());
        return Ok(());
    }
    let result = result_file(&root.join(RESULT))?;
    let race = crate::lerobot::FixtureAct::prepare(root, "lerobot-plugin")?;
    let (harness, work) = (&race.harness, &race.work);
    let selector = work.join("selector");
    run(
        dies_with_parent(&mut Command::new(harness))
            .args(["train-selector", "--task", TASK, "--preset", "smoke", "--iterations", "1"])
            .arg("--act")
            .arg(&race.act)
            .arg("--out")
            .arg(&selector),
        "train-selector",
    )?;
    let image = work.join("selector.f32.ksel");
    run(
        dies_with_parent(&mut Command::new(harness))
            .args(["export", "--format", "f32", "--selector"])
            .arg(&selector)
            .arg("--out")
            .arg(&image),
        "export",
    )?;
    // And one with random weights, whose k' follows its input.
    let random = work.join("random.f32.ksel");
    run(
        crate::cargo()
            .args(["run", "--quiet", "--release", "-p", "host-harness", "--example", "random_selector", "--"])
            .arg(FIXTURE_FEATURES.to_string())
            .arg(&random),
        "random_selector",
    )?;
    let out = work.join("plugin_equivalence.json");
    run(
        dies_with_parent(&mut Command::new(venv.join("bin/python")))
            .arg(root.join("xtask/lerobot/plugin_equivalence.py"))
            .arg("--policy")
            .arg(&race.exported)
            .arg("--act")
            .arg(&race.act)
            .arg("--harness")
            .arg(harness)
            .arg("--image")
            .arg(&image)
            .arg("--random-image")
            .arg(&random)
            .args(["--task", TASK, "--episodes", &episodes.to_string()])
            .arg("--work")
            .arg(work)
            .arg("--out")
            .arg(&out)
            .env("OMP_NUM_THREADS", "1")
            .env("MUJOCO_GL", "egl"),
        "plugin_equivalence.py",
    )?;
    let text = std::fs::read(&out).with_context(|| format!("reading {}", out.display()))?;
    result.write(&text)?;
    println!("lerobot-plugin: wrote {RESULT}");
    Ok(())
}

/// The fixture ACT's selector features: 3 x its d_model of 64.
const FIXTURE_FEATURES: usize = 192;

/// The task both sides run (gym-aloha's AlohaTransferCube-v0).
const TASK: &str = "sim_transfer_cube_scripted";
