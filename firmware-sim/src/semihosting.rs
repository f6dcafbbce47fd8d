//! Semihosting: console output, exit codes, the panic report and the fault
//! handler (which report and exit QEMU with failure, so a panic never looks
//! like a hang or a pass).
//!
//! The console is written with `SYS_WRITE0`, which QEMU sends to the
//! semihosting chardev (`-semihosting-config chardev=..`, a file), never to
//! the UART: opening `:tt` (what `hio::hstdout` does) reaches QEMU's own
//! stdout, which carries the host link.

use core::fmt::{self, Write};
use cortex_m_semihosting::{debug, nr};

/// Collects console text and writes it with `SYS_WRITE0`, a NUL-terminated
/// chunk at a time.
struct Console {
    buf: [u8; 128],
    len: usize,
}

impl Console {
    fn flush(&mut self) {
        if self.len == 0 {
            return;
        }
        self.buf[self.len] = 0;
        // SAFETY: SYS_WRITE0 reads the NUL-terminated string at the given
        // address, which `buf` holds until the call returns.
        unsafe {
            cortex_m_semihosting::syscall1(nr::WRITE0, self.buf.as_ptr() as usize);
        }
        self.len = 0;
    }
}

impl Write for Console {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for &b in s.as_bytes() {
            if self.len == self.buf.len() - 1 {
                self.flush();
            }
            // A NUL would end the string early; show it instead.
            self.buf[self.len] = if b == 0 { b'?' } else { b };
            self.len += 1;
        }
        Ok(())
    }
}

/// Writes one line to the semihosting console.
pub fn println(args: fmt::Arguments<'_>) {
    let mut out = Console { buf: [0; 128], len: 0 };
    let _ = out.write_fmt(args);
    let _ = out.write_str("\n");
    out.flush();
}

/// Exits QEMU with success or failure.
pub fn exit(success: bool) -> ! {
    debug::exit(if success { debug::EXIT_SUCCESS } else { debug::EXIT_FAILURE });
    // Not reached under QEMU; on hardware without a debugger, park here.
    loop {
        cortex_m::asm::wfi();
    }
}

/// What every binary's `#[panic_handler]` calls: the message to the console,
/// then exit with failure.
pub fn report_panic(info: &core::panic::PanicInfo<'_>) -> ! {
    println(format_args!("firmware panicked: {info}"));
    exit(false)
}

/// A fault (bad memory access, undefined instruction) reports its stacked
/// program counter and exits with failure, like a panic, instead of
/// cortex-m-rt's default endless loop that a test would see as a hang.
#[cortex_m_rt::exception]
unsafe fn HardFault(frame: &cortex_m_rt::ExceptionFrame) -> ! {
    println(format_args!("firmware hard fault at pc {:#010x} (lr {:#010x})", frame.pc(), frame.lr()));
    exit(false)
}
