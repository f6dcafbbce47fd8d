//! Host side of the adaptive chunk selector.
//!
//! - [`hil`]: the Cortex-M4F firmware under QEMU, in the loop over its UART link.
//! - [`sim`]: load the ALOHA MuJoCo scenes, step them and render cameras offscreen.
//! - [`torch_check`]: a small libtorch training and safetensors round-trip check.

pub mod dataset;
pub mod demos;
pub mod hil;
pub mod sim;
pub mod torch_check;
