//! `cargo xtask render-reference`: gym-aloha's own frames of a few scenes
//! (xtask/render/gym_aloha_frames.py, scenes in
//! host-harness/tests/fixtures/render/poses.json), written beside them as
//! PNG files with the GL strings of the driver that drew them. The test
//! host-harness/tests/render_reference.rs compares host-harness's
//! as-shipped renderer with them byte for byte.
//!
//! The Python side lives in `target/render-venv` (gym-aloha and its
//! simulator, no torch: about 100 MB).

use std::path::Path;
use std::process::Command;

use anyhow::{bail, Context, Result};
use guarded_io::child::dies_with_parent;

use crate::outputs::owned_file;

/// Installed with their dependencies (the versions gym-aloha 0.1.5 runs on
/// with this project's MuJoCo).
const REQUIREMENTS: &[&str] = &["mujoco==3.17.0", "dm_control==1.0.50", "gymnasium==1.4.0", "imageio>=2.34,<3"];
/// Installed without dependencies.
const NO_DEPS: &[&str] = &["gym-aloha==0.1.5"];

fn run(cmd: &mut Command, what: &str) -> Result<()> {
    let status = cmd.status().with_context(|| format!("cannot start {what}"))?;
    if !status.success() {
        bail!("{what} failed ({status})");
    }
    Ok(())
}

/// Creates the venv unless its stamp says it holds the requirements.
fn ensure_venv(venv: &Path) -> Result<()> {
    let stamp = venv.join("render-reference-installed.txt");
    let want = format!("{REQUIREMENTS:?} {NO_DEPS:?}");
    if std::fs::read_to_string(&stamp).is_ok_and(|s| s == want) {
        return Ok(());
    }
    run(Command::new("python3").args(["-m", "venv"]).arg(venv), "python3 -m venv")?;
    let pip = venv.join("bin/pip");
    run(Command::new(&pip).args(["install", "-q"]).args(REQUIREMENTS), "pip install (gym-aloha's simulator)")?;
    run(Command::new(&pip).args(["install", "-q", "--no-deps"]).args(NO_DEPS), "pip install gym-aloha")?;
    owned_file(&stamp, want.as_bytes())
}

/// Writes the reference frames into host-harness/tests/fixtures/render/.
pub fn reference_frames(root: &Path) -> Result<()> {
    let venv = root.join("target/render-venv");
    ensure_venv(&venv)?;
    let fixtures = root.join("host-harness/tests/fixtures/render");
    run(
        dies_with_parent(&mut Command::new(venv.join("bin/python")))
            .arg(root.join("xtask/render/gym_aloha_frames.py"))
            .arg(fixtures.join("poses.json"))
            .arg(&fixtures)
            .env("MUJOCO_GL", "egl"),
        "gym_aloha_frames.py",
    )?;
    println!("render-reference: wrote the frames and renderer.json into {}", fixtures.display());
    Ok(())
}
