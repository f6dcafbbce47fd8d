//! Cortex-M4F chunk-executor firmware for QEMU's mps2-an386.
//!
//! * [`executor`]: the chunk executor state machine, hardware-free: generic
//!   over a [`executor::Board`] (timer, stack probe) and a [`executor::Link`],
//!   so it builds and is unit-tested on the host too.
//! * [`limits`]: the buffer sizes and clock, shared with the host harness
//!   (re-exported from `selector_core::limits`).
//! * On the microcontroller only (`target_os = "none"`): [`uart`], the CMSDK
//!   UART that carries the host link; [`board`], the image slot, SysTick timing
//!   and stack painting; [`semihosting`], the console, exit codes and the
//!   panic report. The `#[panic_handler]` itself is in each binary.
#![no_std]

#[cfg(test)]
extern crate std;

pub mod executor;

pub use selector_core::limits;

#[cfg(target_os = "none")]
pub mod board;
#[cfg(target_os = "none")]
pub mod semihosting;
#[cfg(target_os = "none")]
pub mod uart;
