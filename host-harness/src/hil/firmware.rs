//! Builds `firmware-sim` for thumbv7em-none-eabihf and runs it under QEMU.
//!
//! The firmware builds with Debian's rustc/cargo 1.96 (`cargo xtask setup`
//! installs them) and `-Zbuild-std=core`; rustup's toolchain has no core for
//! that target here. The environment that rustup's cargo sets for this process
//! is removed so the Debian cargo uses the Debian rustc.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

/// Debian's cargo and rustc.
pub const DEBIAN_CARGO: &str = "/usr/bin/cargo";
/// Debian's rustc.
pub const DEBIAN_RUSTC: &str = "/usr/bin/rustc";
/// The firmware's target triple.
pub const TARGET: &str = "thumbv7em-none-eabihf";

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("host-harness/ has a parent").to_path_buf()
}

/// The firmware crate's directory.
pub fn firmware_dir() -> PathBuf {
    repo_root().join("firmware-sim")
}

/// Builds the firmware (release) and returns the ELF path of binary `bin`.
pub fn build(bin: &str) -> Result<PathBuf, String> {
    for tool in [DEBIAN_CARGO, DEBIAN_RUSTC] {
        if !Path::new(tool).exists() {
            return Err(format!(
                "{tool} not found: run `cargo xtask setup` (installs rustc-web, cargo-web, rust-web-src)"
            ));
        }
    }
    let dir = firmware_dir();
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
    let out = cmd.output().map_err(|e| format!("running {DEBIAN_CARGO}: {e}"))?;
    if !out.status.success() {
        return Err(format!("firmware build failed:\n{}", String::from_utf8_lossy(&out.stderr)));
    }
    let elf = dir.join("target").join(TARGET).join("release").join(bin);
    if !elf.exists() {
        return Err(format!("firmware build produced no {}", elf.display()));
    }
    Ok(elf)
}

/// What a QEMU run printed and how it ended.
#[derive(Debug)]
pub struct QemuRun {
    /// Semihosting console output.
    pub stdout: String,
    /// QEMU's own messages.
    pub stderr: String,
    /// Exit code (the firmware's semihosting exit status), `None` if killed.
    pub code: Option<i32>,
    /// Whether the timeout killed it.
    pub timed_out: bool,
}

/// Boots `elf` on mps2-an386 with semihosting, killing it after `timeout`.
pub fn run_qemu(elf: &Path, extra_args: &[&str], timeout: Duration) -> Result<QemuRun, String> {
    let secs = format!("{}", timeout.as_secs().max(1));
    let mut cmd = Command::new("timeout");
    cmd.args([
        "--signal=KILL",
        &secs,
        "qemu-system-arm",
        "-machine",
        "mps2-an386",
        "-cpu",
        "cortex-m4",
        "-nographic",
        "-monitor",
        "none",
        "-serial",
        "none",
        "-semihosting-config",
        "enable=on,target=native",
    ])
    .args(extra_args)
    .arg("-kernel")
    .arg(elf)
    .stdin(Stdio::null());
    let Output { status, stdout, stderr } = cmd.output().map_err(|e| format!("running qemu-system-arm: {e}"))?;
    let code = status.code();
    Ok(QemuRun {
        stdout: String::from_utf8_lossy(&stdout).into_owned(),
        stderr: String::from_utf8_lossy(&stderr).into_owned(),
        timed_out: code.is_none() || code == Some(137),
        code,
    })
}
