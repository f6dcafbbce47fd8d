//! The one QEMU launcher: mps2-an386 (Cortex-M4F), the semihosting console in
//! a file, optionally the UART link on stdin/stdout and exact instruction
//! counting. [`crate::hil::Mcu`] (the link) and [`crate::hil::firmware::run_qemu`]
//! (console-only runs) both start QEMU through it.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// How to start QEMU for one firmware binary.
#[derive(Debug, Clone)]
pub struct Qemu {
    /// The ELF or raw flash binary to boot.
    pub kernel: PathBuf,
    /// Where the semihosting console (`SYS_WRITE0`) goes.
    pub console: PathBuf,
    /// `-icount shift=0`: one instruction per nanosecond, so SysTick counts
    /// instructions exactly.
    pub icount: bool,
    /// The UART (the link) on QEMU's stdin and stdout; otherwise no serial
    /// port, stdin closed and stdout kept for QEMU's own messages.
    pub link: bool,
}

/// The emulator binary.
pub const QEMU: &str = "qemu-system-arm";

impl Qemu {
    /// A launcher for `kernel` with its console in `console`, no link and no icount.
    pub fn new(kernel: &Path, console: &Path) -> Self {
        Qemu { kernel: kernel.to_path_buf(), console: console.to_path_buf(), icount: false, link: false }
    }

    /// The command line, ready to spawn.
    pub fn command(&self) -> Command {
        let mut cmd = Command::new(QEMU);
        cmd.args(["-machine", "mps2-an386", "-cpu", "cortex-m4", "-display", "none", "-monitor", "none"]);
        if self.link {
            cmd.args(["-chardev", "stdio,id=link,signal=off", "-serial", "chardev:link"]);
        } else {
            cmd.args(["-serial", "none"]);
        }
        cmd.arg("-chardev")
            .arg(format!("file,id=semi,path={}", self.console.display()))
            .args(["-semihosting-config", "enable=on,target=native,chardev=semi"]);
        if self.icount {
            cmd.args(["-icount", "shift=0"]);
        }
        cmd.arg("-kernel").arg(&self.kernel);
        // A killed harness takes its QEMU with it (no emulator left at 100% CPU).
        guarded_io::child::dies_with_parent(&mut cmd);
        if self.link {
            // stdout is the link; QEMU's own messages go to ours.
            cmd.stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::inherit());
        } else {
            cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
        }
        cmd
    }
}

/// The last `lines` lines of a console file (empty when there is none).
pub fn console_tail(console: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(console).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}
