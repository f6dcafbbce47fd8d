//! The policy layer: what a policy name means, and the one episode loop
//! every policy runs. It sits below both [`crate::eval`] (which evaluates
//! policies) and [`crate::selector`] (which trains them), and imports
//! neither.
//!
//! * [`name`]: [`Policy`], a name parsed once, and what a policy is
//!   ([`Traits`]);
//! * [`registry`]: every policy family, one line each;
//! * [`strategies`]: the families, one file each;
//! * [`episode`]: one episode's record, the ACT query, [`Strategy`];
//! * [`chunk_loop`]: the one episode loop.
//!
//! A new policy is one file under [`strategies`] (its parameters, a
//! [`name::PolicyRule`] implementation and a [`registry::Family`]) plus
//! one line in [`registry::SHIPPED`]; `tests/policy_registry.rs` adds one
//! that way.

pub mod chunk_loop;
pub mod episode;
pub mod name;
pub mod registry;
pub mod strategies;

pub use episode::{run_episode, Episode, EpisodeRecord, Strategy};
pub use name::{Numbers, Policy, PolicyFile, SelectorSite, Setup, Traits};
pub use registry::Registry;
pub use strategies::MIN_CUT;

/// ACT's ensembling decay m as the command line spells it (`--ensemble-m`'s
/// default); as f32 it is selector-core's `ACT_DECAY`, what every ensembled
/// buffer computes with.
pub const ACT_M: f64 = 0.01;

// The flag's default and the firmware's decay are one number: a build in
// which they part fails here, not in a result.
const _: () = assert!(ACT_M as f32 == selector_core::chunk::ensemble::ACT_DECAY);
