//! Panics at once, so tests can check that a firmware panic is reported over
//! semihosting and exits QEMU with failure instead of hanging.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
// Linking the library brings in the panic handler.
use firmware_sim as _;

#[entry]
fn main() -> ! {
    let limit = core::hint::black_box(3usize);
    let table = [1u8, 2, 3];
    // An out-of-bounds index: a real panic from core, not a call to panic!.
    let value = table[limit];
    firmware_sim::semihosting::println(format_args!("unreachable {value}"));
    firmware_sim::semihosting::exit(true)
}
