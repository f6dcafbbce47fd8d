//! One door out and one door in for every file the project's commands write
//! or read.
//!
//! - [`output::Output`] is the only way a command writes a file or folder:
//!   it checks the destination before any work, refuses what a user keeps
//!   unless told, holds the one-writer [`lock::OutputLock`], writes through
//!   a temporary sibling and a rename, and never writes through a link.
//! - [`input`] reads JSON strictly: duplicated keys are refused, and every
//!   error names the file, the field and what the file should have been.
//! - [`child`] makes a child process die with its parent.
//!
//! The crate is a leaf: it knows nothing of ACT, tasks or eval files, so
//! host-harness, xtask and the examples all use it.

pub mod child;
pub mod error;
pub mod folder;
pub mod input;
pub mod lock;
pub mod output;

pub use output::{Existing, Output, OutputError};
