//! Cortex-M4F chunk-executor firmware for QEMU's mps2-an386.
//!
//! * [`executor`]: the chunk executor state machine (hardware-free).
//! * [`uart`]: the CMSDK UART that carries the host link.
//! * [`board`]: the image slot, SysTick timing and stack painting.
//! * [`semihosting`]: console, exit codes and the panic handler.
#![no_std]

pub mod board;
pub mod executor;
pub mod semihosting;
pub mod uart;
