//! Helpers for the cross-crate tests: building the Cortex-M4F firmware with
//! Debian's toolchain and running it under QEMU.

pub mod firmware;
