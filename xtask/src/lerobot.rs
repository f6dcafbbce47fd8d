//! `cargo xtask lerobot-fixtures`: the LeRobot fixtures of
//! `host-harness/tests/lerobot.rs` and `tests/lerobot_dataset.rs`, written
//! by lerobot 0.6.1 itself (`xtask/lerobot/make_fixtures.py`).
//!
//! lerobot 0.6.1 needs Python >= 3.12 and torch < 2.12, so it lives in a
//! throwaway venv, `target/lerobot-venv`, apart from the project's
//! libtorch 2.13. The generator also checks the round trip
//! `import-lerobot` -> `export-lerobot` -> LeRobot's `from_pretrained`, and
//! records it in `roundtrip.json`. CI does not run this: the tests read the
//! committed files, with no Python.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};

use crate::pins::LEROBOT;

/// What the venv holds beside lerobot (installed without its
/// dependencies, which are these): torch and torchvision as lerobot 0.6.1
/// bounds them, then lerobot's own requirements and its `dataset` extra
/// (torchcodec left out: the generator encodes with PyAV).
pub const REQUIREMENTS: &[&str] = &[
    "torch==2.11.0",
    "torchvision==0.26.0",
    "numpy==2.2.6",
    "opencv-python-headless>=4.9,<4.14",
    "Pillow>=10,<13",
    "einops>=0.8,<0.9",
    "draccus>=0.11.6,<0.12",
    "huggingface-hub>=1.6,<2",
    "requests>=2.32,<3",
    "gymnasium>=1.1.1,<2",
    "safetensors>=0.4.3,<1",
    "packaging>=24.2,<26",
    "termcolor>=2.4,<4",
    "tqdm>=4.66,<5",
    "cmake>=3.29.0.1,<4.2",
    "setuptools>=71,<82",
    "datasets>=4.8,<5",
    "pandas>=2,<3",
    "pyarrow>=21,<30",
    "av>=15,<16",
    "jsonlines>=4,<5",
];

/// The folder the fixtures are written to.
pub const FIXTURE_DIR: &str = "host-harness/tests/fixtures/lerobot";

/// A Python >= 3.12: `$LEROBOT_PYTHON`, `python3.12` / `python3.13` on the
/// PATH, or one under pyenv.
fn python() -> Result<PathBuf> {
    if let Ok(p) = std::env::var("LEROBOT_PYTHON") {
        return Ok(PathBuf::from(p));
    }
    // A pyenv shim is on the PATH whether or not its version is active: ask it.
    let works = |p: &Path| Command::new(p).arg("--version").output().is_ok_and(|o| o.status.success());
    for name in ["python3.12", "python3.13"] {
        if let Some(p) = crate::setup::which(name).filter(|p| works(p)) {
            return Ok(p);
        }
    }
    let pyenv = std::env::var("HOME").map(|h| PathBuf::from(h).join(".pyenv/versions")).unwrap_or_default();
    let mut found: Vec<PathBuf> = std::fs::read_dir(&pyenv)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| {
            e.file_name().to_string_lossy().starts_with("3.12") || e.file_name().to_string_lossy().starts_with("3.13")
        })
        .map(|e| e.path().join("bin/python3"))
        .filter(|p| works(p))
        .collect();
    found.sort();
    found.into_iter().next().context(
        "lerobot 0.6.1 needs Python >= 3.12 and none was found (python3.12, python3.13, ~/.pyenv/versions/3.1[23]*); set LEROBOT_PYTHON",
    )
}

fn run(cmd: &mut Command, what: &str) -> Result<()> {
    let status = cmd.status().with_context(|| format!("cannot start {what}"))?;
    if !status.success() {
        bail!("{what} failed ({status})");
    }
    Ok(())
}

/// Creates the venv unless its stamp says it holds these pins.
pub fn ensure_venv(root: &Path) -> Result<PathBuf> {
    let venv = root.join("target/lerobot-venv");
    let stamp = venv.join("lerobot-installed.txt");
    let want = format!("{} {} {REQUIREMENTS:?}", LEROBOT.file, LEROBOT.sha256);
    if std::fs::read_to_string(&stamp).is_ok_and(|s| s == want) {
        return Ok(venv);
    }
    let python = python()?;
    println!(
        "lerobot-fixtures: creating {} with {} (torch 2.11 with its CUDA wheels: about 5 GB)",
        venv.display(),
        python.display()
    );
    let _ = std::fs::remove_dir_all(&venv);
    run(Command::new(&python).args(["-m", "venv"]).arg(&venv), "python -m venv")?;
    let pip = venv.join("bin/pip");
    run(Command::new(&pip).args(["install", "-q"]).args(REQUIREMENTS), "pip install")?;
    let wheels = root.join(".deps/wheels");
    std::fs::create_dir_all(&wheels)?;
    let wheel = wheels.join(LEROBOT.file);
    if !wheel.exists() {
        run(
            Command::new(&pip).args(["download", "-q", "--no-deps", "-d"]).arg(&wheels).arg(LEROBOT.requirement),
            "pip download lerobot",
        )?;
    }
    let got = crate::setup::sha256(&wheel)?;
    if got != LEROBOT.sha256 {
        let _ = std::fs::remove_file(&wheel);
        bail!("sha256 mismatch for {}: expected {}, got {got}", LEROBOT.file, LEROBOT.sha256);
    }
    run(Command::new(&pip).args(["install", "-q", "--no-deps"]).arg(&wheel), "pip install lerobot")?;
    std::fs::write(&stamp, want)?;
    Ok(venv)
}

/// Writes the fixtures, checks the round trip through LeRobot, and prints
/// what it wrote.
pub fn fixtures(root: &Path) -> Result<()> {
    let venv = ensure_venv(root)?;
    run(crate::cargo().args(["build", "--release", "-p", "host-harness"]), "cargo build host-harness")?;
    let out = root.join(FIXTURE_DIR);
    let work = root.join("target/lerobot-fixtures");
    run(
        Command::new(venv.join("bin/python"))
            .arg(root.join("xtask/lerobot/make_fixtures.py"))
            .arg("--out")
            .arg(&out)
            .arg("--work")
            .arg(&work)
            .arg("--dataset")
            .arg("--roundtrip")
            .arg(root.join("target/release/host-harness"))
            .env("OMP_NUM_THREADS", "1"),
        "make_fixtures.py",
    )?;
    println!("lerobot-fixtures: wrote {}", out.display());
    Ok(())
}
