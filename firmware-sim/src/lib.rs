//! Cortex-M4F chunk-executor firmware for QEMU's mps2-an386.
//!
//! * [`executor`]: the chunk executor state machine (selector-core's),
//!   hardware-free: generic over a [`executor::Board`] (timer, stack probe)
//!   and a [`executor::Link`], unit-tested on the host in selector-core.
//! * [`limits`]: the buffer sizes and clock, shared with the host harness
//!   (re-exported from `selector_core::limits`).
//! * On the microcontroller only (`target_os = "none"`): [`uart`], the CMSDK
//!   UART that carries the host link; [`board`], the image slot, SysTick timing
//!   and stack painting; [`semihosting`], the console, exit codes and the
//!   panic report. The `#[panic_handler]` itself is in each binary.
#![no_std]

/// The chunk executor, which lives in selector-core so that the firmware,
/// host-harness and Python share one implementation.
pub use selector_core::executor;

pub use selector_core::limits;

#[cfg(target_os = "none")]
pub mod board;
#[cfg(target_os = "none")]
pub mod semihosting;
#[cfg(target_os = "none")]
pub mod uart;
