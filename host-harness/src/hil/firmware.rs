//! Builds `firmware-sim` for thumbv7em-none-eabihf and runs it under QEMU
//! (through the one launcher, [`super::qemu`]).
//!
//! The firmware builds with Debian's rustc/cargo 1.96 (`cargo xtask setup`
//! installs them) and `-Zbuild-std=core`; rustup's toolchain has no core for
//! that target here. The environment that rustup's cargo sets for this process
//! is removed so the Debian cargo uses the Debian rustc.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use super::error::{io, HilError, Result};
use super::qemu::{Qemu, QEMU};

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
pub fn build(bin: &str) -> Result<PathBuf> {
    for tool in [DEBIAN_CARGO, DEBIAN_RUSTC] {
        if !Path::new(tool).exists() {
            return Err(HilError::MissingTool {
                tool: tool.to_string(),
                hint: "run `cargo xtask setup` (installs rustc-web, cargo-web, rust-web-src)",
            });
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
    let out = cmd.output().map_err(|source| HilError::Spawn { tool: DEBIAN_CARGO.into(), source })?;
    if !out.status.success() {
        return Err(HilError::Build { stderr: String::from_utf8_lossy(&out.stderr).into_owned() });
    }
    let elf = dir.join("target").join(TARGET).join("release").join(bin);
    if !elf.exists() {
        return Err(HilError::NoBinary(elf));
    }
    Ok(elf)
}

/// What a QEMU run wrote and how it ended.
#[derive(Debug)]
pub struct QemuRun {
    /// The firmware's semihosting console (the chardev file).
    pub console: String,
    /// QEMU's stdout (empty: with no serial port nothing writes there).
    pub stdout: String,
    /// QEMU's own messages.
    pub stderr: String,
    /// Exit code (the firmware's semihosting exit status), `None` if killed.
    pub code: Option<i32>,
    /// Whether the timeout killed it.
    pub timed_out: bool,
}

/// Boots `elf` on mps2-an386 with its semihosting console in a temporary
/// file (returned in [`QemuRun::console`]), killing it after `timeout`.
pub fn run_qemu(elf: &Path, extra_args: &[&str], timeout: Duration) -> Result<QemuRun> {
    static RUNS: AtomicU64 = AtomicU64::new(0);
    let n = RUNS.fetch_add(1, Ordering::Relaxed);
    let console = std::env::temp_dir().join(format!("ksel-qemu-{}-{n}.console.log", std::process::id()));
    let _ = std::fs::remove_file(&console);
    let mut cmd = Qemu::new(elf, &console).command();
    cmd.args(extra_args);
    let mut child = cmd.spawn().map_err(|source| HilError::Spawn { tool: QEMU.into(), source })?;
    let drain = |pipe: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut text = Vec::new();
            if let Some(mut p) = pipe {
                let _ = p.read_to_end(&mut text);
            }
            String::from_utf8_lossy(&text).into_owned()
        })
    };
    let stdout = drain(child.stdout.take().map(|p| Box::new(p) as Box<dyn Read + Send>));
    let stderr = drain(child.stderr.take().map(|p| Box::new(p) as Box<dyn Read + Send>));
    let deadline = Instant::now() + timeout;
    let (status, timed_out) = loop {
        match child.try_wait().map_err(io("waiting for QEMU"))? {
            Some(status) => break (status, false),
            None if Instant::now() >= deadline => {
                let _ = child.kill();
                break (child.wait().map_err(io("waiting for QEMU"))?, true);
            }
            None => std::thread::sleep(Duration::from_millis(10)),
        }
    };
    let run = QemuRun {
        console: std::fs::read_to_string(&console).unwrap_or_default(),
        stdout: stdout.join().unwrap_or_default(),
        stderr: stderr.join().unwrap_or_default(),
        code: if timed_out { None } else { status.code() },
        timed_out,
    };
    let _ = std::fs::remove_file(&console);
    Ok(run)
}
