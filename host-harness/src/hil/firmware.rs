//! The firmware's ELF files, and running one under QEMU (through the one
//! launcher, [`super::qemu`]).
//!
//! This library never builds the firmware: `cargo xtask firmware` (and every
//! xtask command that needs it) builds `firmware-sim` with Debian's toolchain
//! and points [`FIRMWARE_DIR_VAR`] at the ELF files. Without the variable the
//! ELFs are looked for where that build puts them, under the current folder
//! or a parent of it (the repository root, like `weights/`).
// direct-writes: QEMU's scratch console files in the system temp dir, named by process id

use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use super::error::{io, HilError, Result};
use super::qemu::{Qemu, QEMU};

/// The environment variable naming the folder of the firmware ELF files.
pub const FIRMWARE_DIR_VAR: &str = "KSEL_FIRMWARE_DIR";

/// Where `cargo xtask firmware` leaves the ELF files, from the repository root.
pub const DEFAULT_FIRMWARE_DIR: &str = "firmware-sim/target/thumbv7em-none-eabihf/release";

/// The folder of the firmware ELF files: [`FIRMWARE_DIR_VAR`], or else
/// [`DEFAULT_FIRMWARE_DIR`] under the current folder or the nearest parent
/// that has it (so that tests, which run in their crate's folder, find it).
pub fn firmware_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os(FIRMWARE_DIR_VAR) {
        return PathBuf::from(dir);
    }
    let here = std::env::current_dir().unwrap_or_default();
    here.ancestors()
        .map(|d| d.join(DEFAULT_FIRMWARE_DIR))
        .find(|d| d.is_dir())
        .unwrap_or_else(|| PathBuf::from(DEFAULT_FIRMWARE_DIR))
}

/// The ELF of firmware binary `bin` (`firmware-sim`, `smoke`, `panic-probe`).
///
/// # Errors
/// When it has not been built, saying how to build it.
pub fn elf(bin: &str) -> Result<PathBuf> {
    let path = firmware_dir().join(bin);
    if path.is_file() {
        Ok(path)
    } else {
        Err(HilError::NoBinary(path))
    }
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
