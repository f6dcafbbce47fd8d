//! ACT (Action Chunking with Transformers, Zhao et al. 2023) in libtorch.
//!
//! - [`config`]: the architecture ([`config::ActConfig`]), the optimisation
//!   ([`config::TrainConfig`]) and the TOML presets (`presets/act/*.toml`).
//! - [`model`]: the network (CVAE encoder, the forward passes, loss), with
//!   the tensor shapes of each step, over `backbone` (ResNet18, small CNN)
//!   and `transformer` (attention, encoder and decoder layers).
//! - [`kernels`]: the library behind the inference-time layers, a choice
//!   each policy carries, and [`kernels::Pass`] (training or evaluation);
//!   [`probe`]: the small network whose output hash the numerics
//!   fingerprint records.
//! - [`policy`]: normalisation, the batched inference call the selector
//!   uses ([`policy::ActPolicy::infer`]), and checkpoints.
//! - [`data`], [`checkpoint`], [`train`] (with the shared [`crate::optim`]): `train-act` (the data and
//!   its batches, AdamW, atomic resumable checkpoints, the loop).
//! - [`ship`]: `ship-act`; [`bench`]: `bench act`; [`onnx`]: the inference
//!   graph as an ONNX model, for the runtimes `cargo xtask bench-runtimes` races;
//!   [`openvino`]: that graph on OpenVINO's CPU plugin (`--act-kernels openvino`).
//!
//! Backbones train from scratch: no pretrained weights can be downloaded here.

mod backbone;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod fingerprint;
pub mod kernels;
pub mod latency;
pub mod model;
pub mod onnx;
pub mod openvino;
pub mod policy;
pub mod probe;
pub mod ship;
pub mod train;
mod transformer;

pub use config::{ActConfig, BackboneKind, Preset, TrainConfig};
pub use model::ActModel;
pub use policy::{ActInference, ActPolicy, CheckpointConfig, Normalization, WeightStorage};
