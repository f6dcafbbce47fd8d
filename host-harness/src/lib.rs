//! Host side of the adaptive chunk selector.
//!
//! - [`act`]: ACT in libtorch (model, policy, checkpoints, training).
//! - [`hil`]: the Cortex-M4F firmware under QEMU, in the loop over its UART link.
//! - [`malloc`]: glibc settings that keep freed tensor memory for reuse.
//! - [`sim`]: load the ALOHA MuJoCo scenes, step them and render cameras offscreen.
//! - [`torch_check`]: a small libtorch training and safetensors round-trip check.

pub mod act;
pub mod dataset;
pub mod demos;
pub mod eval;
pub mod hil;
pub mod malloc;
pub mod selector;
pub mod sim;
pub mod torch_check;
