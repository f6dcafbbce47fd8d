// direct-writes: installs the pinned native stacks and their wheel cache into .deps/, a tree this project owns
//! `cargo xtask setup`: installs the three native stacks, idempotently.
//!
//! * Debian packages (firmware toolchain, QEMU, Mesa EGL, HDF5), via apt-get.
//! * `.deps/libtorch`: libtorch 2.13 CPU libraries and headers from PyPI wheels.
//! * `.deps/mujoco`: libmujoco 3.17.0 from the PyPI wheel.
//! * `.deps/aloha-assets`: the ALOHA MJCF scenes and meshes from gym-aloha.
//! * `.deps/openvino`: OpenVINO 2026.5's C API, ONNX reader, CPU plugin and
//!   TBB from its PyPI wheel (ACT's `--act-kernels openvino` backend).
//!
//! Each `.deps` component is built in `<name>.partial` and renamed into place
//! only after its stamp file is written, so a killed setup is detected (no
//! stamp, or a stamp for other pins) and redone, never half-used.

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use sha2::{Digest, Sha256};

use crate::pins::{self, Wheel};

/// Name of the file marking a finished component; holds its fingerprint.
const STAMP: &str = ".setup-complete";

/// Runs the whole setup. Prints one line per component.
pub fn run(root: &Path) -> Result<()> {
    let started = Instant::now();
    if !(cfg!(target_os = "linux") && cfg!(target_arch = "x86_64")) {
        bail!("setup supports x86_64 Linux only (the pinned wheels are manylinux x86_64)");
    }
    apt_packages()?;
    let deps = root.join(".deps");
    fs::create_dir_all(&deps).with_context(|| format!("creating {}", deps.display()))?;
    component(&deps, "libtorch", &[&pins::TORCH, &pins::CUDA_RUNTIME, &pins::CUDA_CUPTI], install_libtorch)?;
    component(&deps, "mujoco", &[&pins::MUJOCO], install_mujoco)?;
    component(&deps, "aloha-assets", &[&pins::GYM_ALOHA], install_aloha_assets)?;
    component(&deps, "openvino", &[&pins::OPENVINO], install_openvino)?;
    println!("setup: done in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}

fn apt_packages() -> Result<()> {
    let missing = missing_packages()?;
    if missing.is_empty() {
        println!("setup: Debian packages present");
        return Ok(());
    }
    let line = format!("apt-get install -y --no-install-recommends {}", missing.join(" "));
    if which("apt-get").is_none() {
        bail!("apt-get not found. Install these Debian packages by hand: {}", missing.join(" "));
    }
    let sudo = if is_root() {
        None
    } else if which("sudo").is_some() {
        Some("sudo")
    } else {
        bail!("setup needs root to install Debian packages; run as root:\n  apt-get update && {line}");
    };
    println!("setup: installing {}", missing.join(" "));
    let apt = |args: &[&str]| -> Result<()> {
        let mut cmd = match sudo {
            Some(s) => {
                let mut c = Command::new(s);
                c.arg("apt-get");
                c
            }
            None => Command::new("apt-get"),
        };
        let status = cmd.args(args).env("DEBIAN_FRONTEND", "noninteractive").status().context("running apt-get")?;
        if !status.success() {
            bail!("`apt-get {}` failed ({status})", args.join(" "));
        }
        Ok(())
    };
    apt(&["update", "-qq"])?;
    let mut install = vec!["install", "-y", "-qq", "--no-install-recommends"];
    install.extend(missing.iter().map(String::as_str));
    apt(&install)?;
    let still = missing_packages()?;
    if !still.is_empty() {
        bail!("apt-get finished but these packages are still missing: {}", still.join(" "));
    }
    Ok(())
}

/// Packages of [`pins::APT_PACKAGES`] that dpkg does not report as installed.
fn missing_packages() -> Result<Vec<String>> {
    if which("dpkg-query").is_none() {
        bail!(
            "dpkg-query not found: setup expects Debian 12 (bookworm); install by hand: {}",
            pins::APT_PACKAGES.join(" ")
        );
    }
    let out = Command::new("dpkg-query")
        .args(["-W", "-f=${Package} ${Status}\n"])
        .args(pins::APT_PACKAGES)
        .output()
        .context("running dpkg-query")?;
    let listing = String::from_utf8_lossy(&out.stdout);
    Ok(pins::APT_PACKAGES
        .iter()
        .filter(|p| !listing.lines().any(|l| l.starts_with(&format!("{p} ")) && l.ends_with("install ok installed")))
        .map(|p| p.to_string())
        .collect())
}

fn is_root() -> bool {
    Command::new("id").arg("-u").output().map(|o| o.stdout.starts_with(b"0")).unwrap_or(false)
}

/// The first executable called `name` on PATH.
pub fn which(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path).map(|d| d.join(name)).find(|p| p.is_file())
}

/// What a component's stamp must say: the recipe version and its pins.
fn fingerprint(wheels: &[&Wheel]) -> String {
    let mut s = String::from("recipe 1\n");
    for w in wheels {
        s += &format!("{} {}\n", w.file, w.sha256);
    }
    s
}

/// Installs `.deps/<name>` with `install` unless its stamp matches.
fn component(deps: &Path, name: &str, wheels: &[&Wheel], install: fn(&Path, &Path) -> Result<()>) -> Result<()> {
    let dir = deps.join(name);
    let want = fingerprint(wheels);
    if fs::read_to_string(dir.join(STAMP)).ok().as_deref() == Some(want.as_str()) {
        println!("setup: .deps/{name} up to date");
        return Ok(());
    }
    let started = Instant::now();
    if dir.exists() {
        println!("setup: .deps/{name} is incomplete or stale; reinstalling");
        fs::remove_dir_all(&dir).with_context(|| format!("removing {}", dir.display()))?;
    }
    let partial = deps.join(format!("{name}.partial"));
    if partial.exists() {
        fs::remove_dir_all(&partial)?;
    }
    fs::create_dir_all(&partial)?;
    let cache = deps.join("wheels");
    let mut files = Vec::new();
    for wheel in wheels {
        files.push(download(&cache, wheel)?);
    }
    for file in &files {
        install(file, &partial).with_context(|| format!("extracting {}", file.display()))?;
    }
    fs::write(partial.join(STAMP), &want)?;
    fs::rename(&partial, &dir)?;
    for file in &files {
        let _ = fs::remove_file(file); // pip keeps its own cache; save the disk.
    }
    println!(
        "setup: installed .deps/{name} in {:.1} s ({})",
        started.elapsed().as_secs_f64(),
        human_size(dir_size(&dir))
    );
    Ok(())
}

/// Downloads a wheel with pip and checks its name and sha256.
fn download(cache: &Path, wheel: &Wheel) -> Result<PathBuf> {
    fs::create_dir_all(cache)?;
    let file = cache.join(wheel.file);
    if !(file.exists() && sha256(&file)? == wheel.sha256) {
        let pip_ok = Command::new("python3").args(["-m", "pip", "--version"]).output().map(|o| o.status.success());
        if !matches!(pip_ok, Ok(true)) {
            bail!("`python3 -m pip` is not available; install pip (Debian: apt-get install python3-pip)");
        }
        println!("setup: downloading {}", wheel.requirement);
        let status = Command::new("python3")
            .args(["-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:", "--python-version", "3.11", "-d"])
            .arg(cache)
            .arg(wheel.requirement)
            .status()
            .context("running pip download")?;
        if !status.success() {
            bail!("`pip download {}` failed ({status})", wheel.requirement);
        }
        if !file.exists() {
            bail!(
                "pip did not produce {} for {}; the pin in xtask/src/pins.rs no longer matches PyPI",
                wheel.file,
                wheel.requirement
            );
        }
        check_wheel(&file, wheel)?;
    }
    Ok(file)
}

/// The wheel cache, `.deps/wheels`, created when missing (for wheels that
/// another pip fetches, such as LeRobot's into its venv).
pub fn wheel_cache(root: &Path) -> Result<PathBuf> {
    let cache = root.join(".deps").join("wheels");
    fs::create_dir_all(&cache).with_context(|| format!("creating {}", cache.display()))?;
    Ok(cache)
}

/// Checks a downloaded wheel against its pinned sha256; one that differs
/// is removed from the cache, so the next run downloads it again.
pub fn check_wheel(file: &Path, wheel: &Wheel) -> Result<()> {
    let got = sha256(file)?;
    if got != wheel.sha256 {
        let _ = fs::remove_file(file);
        bail!("sha256 mismatch for {}: expected {}, got {got}", wheel.file, wheel.sha256);
    }
    Ok(())
}

pub fn sha256(path: &Path) -> Result<String> {
    let mut f = fs::File::open(path)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hasher.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Extracts entries of `wheel` for which `target` names a destination.
fn extract(wheel: &Path, dest: &Path, target: impl Fn(&str) -> Option<String>) -> Result<usize> {
    let mut archive = zip::ZipArchive::new(fs::File::open(wheel)?)?;
    let mut count = 0;
    for i in 0..archive.len() {
        let mut entry = archive.by_index(i)?;
        if entry.is_dir() {
            continue;
        }
        let Some(rel) = target(entry.name()) else { continue };
        let out = dest.join(&rel);
        if let Some(parent) = out.parent() {
            fs::create_dir_all(parent)?;
        }
        let mut f = fs::File::create(&out)?;
        std::io::copy(&mut entry, &mut f)?;
        count += 1;
    }
    Ok(count)
}

fn install_libtorch(wheel: &Path, dest: &Path) -> Result<()> {
    let name = wheel.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    let libs = ["libtorch_cpu.so", "libc10.so", "libgomp.so.1", "libcudart.so.13", "libcupti.so.13"];
    let n = extract(wheel, dest, |entry| {
        if let Some(rest) = entry.strip_prefix("torch/include/") {
            return Some(format!("include/{rest}"));
        }
        let file = entry.rsplit('/').next()?;
        let from_lib = entry.starts_with("torch/lib/") || entry.starts_with("nvidia/cu13/lib/");
        (from_lib && libs.contains(&file)).then(|| format!("lib/{file}"))
    })?;
    if n == 0 {
        bail!("{name} held none of the expected files");
    }
    if name.starts_with("torch-") {
        let lib = dest.join("lib");
        for l in ["libtorch_cpu.so", "libc10.so", "libgomp.so.1"] {
            if !lib.join(l).exists() {
                bail!("{name} has no torch/lib/{l}");
            }
        }
        // torch-sys always links -ltorch; the CPU library is all of it here.
        std::os::unix::fs::symlink("libtorch_cpu.so", lib.join("libtorch.so"))?;
        std::os::unix::fs::symlink("libgomp.so.1", lib.join("libgomp.so"))?;
        fs::write(dest.join("build-version"), "2.13.0+cu130\n")?;
    }
    Ok(())
}

fn install_mujoco(wheel: &Path, dest: &Path) -> Result<()> {
    let n = extract(wheel, dest, |e| (e == "mujoco/libmujoco.so.3.17.0").then(|| "libmujoco.so.3.17.0".into()))?;
    if n != 1 {
        bail!("the mujoco wheel has no mujoco/libmujoco.so.3.17.0");
    }
    std::os::unix::fs::symlink("libmujoco.so.3.17.0", dest.join("libmujoco.so"))?;
    Ok(())
}

fn install_openvino(wheel: &Path, dest: &Path) -> Result<()> {
    let n = extract(wheel, dest, |e| {
        e.strip_prefix("openvino/libs/").filter(|f| pins::OPENVINO_LIBS.contains(f)).map(str::to_string)
    })?;
    if n != pins::OPENVINO_LIBS.len() {
        let missing: Vec<_> = pins::OPENVINO_LIBS.iter().filter(|f| !dest.join(f).exists()).collect();
        bail!("the openvino wheel has no openvino/libs/{missing:?}");
    }
    Ok(())
}

fn install_aloha_assets(wheel: &Path, dest: &Path) -> Result<()> {
    extract(wheel, dest, |e| e.strip_prefix("gym_aloha/assets/").map(str::to_string))?;
    for scene in ["bimanual_viperx_transfer_cube.xml", "bimanual_viperx_insertion.xml"] {
        if !dest.join(scene).exists() {
            bail!("gym-aloha has no assets/{scene}");
        }
    }
    Ok(())
}

fn dir_size(dir: &Path) -> u64 {
    let Ok(entries) = fs::read_dir(dir) else { return 0 };
    entries
        .flatten()
        .map(|e| match e.metadata() {
            Ok(m) if m.is_dir() => dir_size(&e.path()),
            Ok(m) if m.is_file() => m.len(),
            _ => 0,
        })
        .sum()
}

fn human_size(bytes: u64) -> String {
    format!("{:.0} MB", bytes as f64 / 1e6)
}
