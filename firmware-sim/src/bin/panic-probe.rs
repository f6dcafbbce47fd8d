//! Panics at once, so tests can check that a firmware panic's message reaches
//! the semihosting console and QEMU exits with failure instead of hanging.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use firmware_sim::semihosting;

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    semihosting::report_panic(info)
}

#[entry]
fn main() -> ! {
    let limit = core::hint::black_box(3usize);
    let table = [1u8, 2, 3];
    // An out-of-bounds index: a real panic from core, not a call to panic!.
    let value = table[limit];
    semihosting::println(format_args!("unreachable {value}"));
    semihosting::exit(true)
}
