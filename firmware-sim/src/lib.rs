//! Cortex-M4F firmware support running selector-core under QEMU (mps2-an386):
//! semihosting console, exit codes and the panic handler shared by the
//! firmware's binaries.
#![no_std]

pub mod semihosting;
