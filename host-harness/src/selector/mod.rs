//! The adaptive chunk selector on the host: its actor-critic network in tch,
//! the PPO algorithm that trains it, and export to selector-core flash images.
//!
//! * [`config`]: the run's configuration (a leaf: the presets deserialize
//!   into it, every other module reads it).
//! * [`budget`]: a target number of queries, reached by dual ascent on the
//!   query cost.
//! * [`network`]: actor (the selector MLP) and critic, shapes matching
//!   selector-core's so the actor exports one-to-one.
//! * [`ppo`]: PPO-clip with GAE(lambda), in one place with every equation visible.
//! * [`export`]: tch actor -> `SelectorParams` -> `.ksel` (f32 or q8).
//! * [`options`]: checks of the training options (candidates, reward weights).
//! * [`preset`]: the TOML presets (`presets/selector/*.toml`).
//! * [`reward`]: a decision's reward behind one trait ([`reward::ChunkReward`]).
//! * [`rollout`]: episodes on several environments, ACT batched over them.
//! * [`checkpoint`]: the run's folder, atomic and exactly resumable.
//! * [`train`]: `train-selector`, the loop.
//! * [`labels`]: `oracle-labels`, the rollout oracle's branch outcomes as data.
//! * [`distill`]: `distill-selector`, a selector trained on those outcomes.
//! * [`upgrade`]: `upgrade-image`, an image from before format version 4
//!   given the task and ACT it was trained for.

pub mod budget;
pub mod checkpoint;
pub mod config;
pub mod distill;
pub mod export;
pub mod labels;
pub mod network;
pub mod options;
pub mod ppo;
pub mod preset;
pub mod reward;
pub mod rollout;
pub mod train;
pub mod upgrade;
