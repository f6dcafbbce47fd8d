//! Builds `firmware-sim` for thumbv7em-none-eabihf. Only xtask builds the
//! firmware; the host libraries and binaries read the ELF files from the
//! folder this returns (`KSEL_FIRMWARE_DIR`, which xtask sets for the
//! commands it runs).
//!
//! The firmware builds with Debian's rustc/cargo 1.96 (`cargo xtask setup`
//! installs them) and `-Zbuild-std=core`; rustup's toolchain has no core for
//! that target here. The environment that rustup's cargo sets for this
//! process is removed so the Debian cargo uses the Debian rustc.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};

/// Debian's cargo.
const DEBIAN_CARGO: &str = "/usr/bin/cargo";
/// Debian's rustc.
const DEBIAN_RUSTC: &str = "/usr/bin/rustc";
/// The firmware's target triple.
const TARGET: &str = "thumbv7em-none-eabihf";
/// The variable the host side reads the ELF folder from
/// (`host_harness::hil::firmware::FIRMWARE_DIR_VAR`).
pub const FIRMWARE_DIR_VAR: &str = "KSEL_FIRMWARE_DIR";

/// Builds every firmware binary (release) and returns the folder of the ELFs.
///
/// # Errors
/// A missing toolchain (with what to install) or a failed build.
pub fn build(root: &Path) -> Result<PathBuf> {
    for tool in [DEBIAN_CARGO, DEBIAN_RUSTC] {
        if !Path::new(tool).exists() {
            bail!("{tool} not found: run `cargo xtask setup` (installs rustc-web, cargo-web, rust-web-src)");
        }
    }
    let dir = root.join("firmware-sim");
    let mut cmd = Command::new(DEBIAN_CARGO);
    cmd.current_dir(&dir).args(["build", "--release", "--quiet", "--bins"]);
    for var in [
        "RUSTUP_TOOLCHAIN",
        "RUSTUP_HOME",
        "CARGO",
        "RUSTC",
        "RUSTDOC",
        "RUSTC_WRAPPER",
        "CARGO_TARGET_DIR",
        "RUSTFLAGS",
        "CARGO_ENCODED_RUSTFLAGS",
        "CARGO_BUILD_TARGET",
    ] {
        cmd.env_remove(var);
    }
    // Drop rustup's toolchain directory from PATH so nothing picks its rustc.
    if let Some(path) = std::env::var_os("PATH") {
        let kept: Vec<PathBuf> =
            std::env::split_paths(&path).filter(|p| !p.to_string_lossy().contains("/.rustup/toolchains/")).collect();
        cmd.env("PATH", std::env::join_paths(kept).unwrap_or(path));
    }
    cmd.env("RUSTC", DEBIAN_RUSTC).env("RUSTC_BOOTSTRAP", "1");
    // Panic locations embed source paths: map the clone's folder and cargo's
    // home to fixed names, so the firmware's bytes (and its reported size) do
    // not depend on where the clone or the registry sits. `--config` arrays
    // join the config file's rustflags instead of replacing them.
    let cargo_home = std::env::var_os("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cargo")));
    let mut remaps = vec![format!("--remap-path-prefix={}=/ksel", root.display())];
    if let Some(home) = cargo_home {
        remaps.push(format!("--remap-path-prefix={}=/cargo", home.display()));
    }
    let flags: Vec<String> = remaps.iter().map(|r| format!("{r:?}")).collect();
    cmd.arg("--config").arg(format!("target.{TARGET}.rustflags=[{}]", flags.join(", ")));
    let out = cmd.output().with_context(|| format!("running {DEBIAN_CARGO}"))?;
    if !out.status.success() {
        bail!("firmware build failed:\n{}", String::from_utf8_lossy(&out.stderr));
    }
    let elfs = dir.join("target").join(TARGET).join("release");
    for bin in ["firmware-sim", "smoke", "panic-probe"] {
        if !elfs.join(bin).is_file() {
            bail!("the firmware build produced no {}", elfs.join(bin).display());
        }
    }
    Ok(elfs)
}

/// Builds the firmware and points [`FIRMWARE_DIR_VAR`] at it for every
/// command this process starts from now on.
///
/// # Errors
/// As [`build`].
pub fn build_for_children(root: &Path) -> Result<()> {
    let elfs = build(root)?;
    // xtask is single-threaded here: nothing reads the environment concurrently.
    std::env::set_var(FIRMWARE_DIR_VAR, &elfs);
    Ok(())
}
