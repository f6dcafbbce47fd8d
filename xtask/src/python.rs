//! `cargo xtask python`: builds the `ksel` Python package (python/, pyo3
//! with abi3, built by maturin) into a wheel, installs it in
//! `target/python-venv` beside the pinned tools (xtask/src/pins.rs), and
//! runs its pytest suite and ruff. `cargo xtask test` runs it.
//!
//! The wheel lands in `target/python-wheels/`; `pip install` it (or
//! `pip install ./python`, which builds it the same way) into any
//! environment with CPython >= 3.10.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result};
use guarded_io::child::dies_with_parent;

use crate::peers::run;
use crate::pins::PYTHON_WHEELS;
use crate::runtimes::pinned_venv;

/// Creates the venv from the pinned wheels unless its stamp says it is done.
fn ensure_venv(venv: &Path) -> Result<()> {
    pinned_venv(venv, &PYTHON_WHEELS, "python", "python: maturin, numpy, pytest, ruff: about 60 MB")
}

/// Builds the wheel with maturin into `target/python-wheels/`; returns its path.
fn build_wheel(root: &Path, venv: &Path) -> Result<PathBuf> {
    let out = root.join("target/python-wheels");
    let python = venv.join("bin").join("python");
    run(
        dies_with_parent(&mut Command::new(venv.join("bin").join("maturin")))
            .args(["build", "--release", "--quiet", "--manifest-path"])
            .arg(root.join("python/Cargo.toml"))
            .arg("--interpreter")
            .arg(&python)
            .arg("--out")
            .arg(&out),
        "maturin build",
    )?;
    // This version's wheel (maturin replaces it on every build).
    let name = format!("ksel-{}-", env!("CARGO_PKG_VERSION"));
    let wheel = std::fs::read_dir(&out)
        .with_context(|| format!("reading {}", out.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| {
            let file = p.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
            file.starts_with(&name) && file.ends_with(".whl")
        })
        .with_context(|| format!("maturin wrote no {name}*.whl into {}", out.display()))?;
    Ok(wheel)
}

/// The ksel wheel, built now (with the pinned tools' venv).
pub fn wheel(root: &Path) -> Result<PathBuf> {
    let venv = root.join("target/python-venv");
    ensure_venv(&venv)?;
    build_wheel(root, &venv)
}

/// Builds and installs the package, then runs pytest and ruff unless `build_only`.
pub fn run_python(root: &Path, build_only: bool) -> Result<()> {
    let venv = root.join("target/python-venv");
    ensure_venv(&venv)?;
    let wheel = build_wheel(root, &venv)?;
    run(
        Command::new(venv.join("bin").join("pip"))
            .args(["install", "-q", "--no-deps", "--force-reinstall"])
            .arg(&wheel),
        "pip install the ksel wheel",
    )?;
    println!("python: installed {}", wheel.display());
    if build_only {
        return Ok(());
    }
    let bin = venv.join("bin");
    run(
        dies_with_parent(&mut Command::new(bin.join("python")))
            .args(["-m", "pytest", "-q", "-p", "no:cacheprovider"])
            .arg(root.join("python/tests"))
            .current_dir(root),
        "pytest python/tests",
    )?;
    run(Command::new(bin.join("ruff")).args(["check", "--no-cache"]).arg(root.join("python")), "ruff check python")?;
    run(
        Command::new(bin.join("ruff")).args(["format", "--check", "--no-cache"]).arg(root.join("python")),
        "ruff format --check python",
    )
}
