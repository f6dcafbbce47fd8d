//! Host side of the adaptive chunk selector.
//!
//! - [`sim`]: load the ALOHA MuJoCo scenes, step them and render cameras offscreen.
//! - [`torch_check`]: a small libtorch training and safetensors round-trip check.

pub mod sim;
pub mod torch_check;
