//! ACT (Action Chunking with Transformers, Zhao et al. 2023) in libtorch.
//!
//! - [`config`]: the architecture ([`config::ActConfig`]), the optimisation
//!   ([`config::TrainConfig`]) and the TOML presets (`presets/act/*.toml`).
//! - [`model`]: the network (backbone, transformer encoder and decoder, CVAE
//!   encoder, loss), with the tensor shapes of each step.
//! - [`policy`]: normalisation, the batched inference call the selector
//!   uses ([`policy::ActPolicy::infer`]), and checkpoints.
//! - [`train`]: `train-act` (sampling, AdamW, validation, resumable checkpoints).
//!
//! Backbones train from scratch: no pretrained weights can be downloaded here.

pub mod bench;
pub mod config;
pub mod model;
pub mod policy;
pub mod ship;
pub mod train;

pub use config::{ActConfig, BackboneKind, Preset, TrainConfig};
pub use model::ActModel;
pub use policy::{ActInference, ActPolicy, CheckpointConfig, Normalization, WeightStorage};
