//! Semihosting: console output, the command line, exit codes, and the panic
//! handler (which reports and exits QEMU with failure, so a panic never looks
//! like a hang or a pass).

use core::fmt::{self, Write};
use cortex_m_semihosting::{debug, hio};

/// Writes one line to the host's stdout.
pub fn println(args: fmt::Arguments<'_>) {
    if let Ok(mut out) = hio::hstdout() {
        let _ = out.write_fmt(args);
        let _ = out.write_str("\n");
    }
}

/// Exits QEMU with success or failure.
pub fn exit(success: bool) -> ! {
    debug::exit(if success { debug::EXIT_SUCCESS } else { debug::EXIT_FAILURE });
    // Not reached under QEMU; on hardware without a debugger, park here.
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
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
