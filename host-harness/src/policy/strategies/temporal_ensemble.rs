//! `temporal_ensemble`: ACT's temporal ensembling. A query every step,
//! each target the ensemble of every chunk covering the step: `fixed_k1`
//! over the exact ensembled buffer, the one ensembling implementation.

use std::any::Any;
use std::sync::Arc;

use anyhow::Result;
use selector_core::Execution;

use crate::execution::ChunkStream;
use crate::policy::chunk_loop::{ChunkRunner, Looped};
use crate::policy::episode::Strategy;
use crate::policy::name::{Decay, PolicyRule, Setup, Traits};
use crate::policy::registry::Family;

/// The family.
pub const FAMILY: Family = Family {
    pattern: "temporal_ensemble",
    takes_file: false,
    summary: "ACT's temporal ensembling: a query every step, each target averages every chunk covering it",
    parse,
};

/// Temporal ensembling, with the flag's decay m.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TemporalEnsemble;

fn parse(name: &str) -> Option<Result<Arc<dyn PolicyRule>>> {
    (name == "temporal_ensemble").then(|| Ok(Arc::new(TemporalEnsemble) as _))
}

impl PolicyRule for TemporalEnsemble {
    fn traits(&self) -> Traits {
        Traits {
            execution: Execution::Ensembled,
            fixed_k: None,
            chooses_k: false,
            selector: None,
            decay: Decay::FlagUnrecorded,
            on_mcu: false,
        }
    }

    fn build(&self, setup: &Setup<'_>) -> Result<Box<dyn Strategy>> {
        Ok(Box::new(temporal_ensemble(setup.ensemble_m)?))
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

/// Temporal ensembling with decay `m`.
///
/// # Errors
/// `m` is not finite and >= 0.
pub fn temporal_ensemble(m: f32) -> Result<impl Strategy> {
    let runner = ChunkRunner::new(ChunkStream::exact(Execution::Ensembled, m)?);
    Ok(Looped::new(runner, false, |_| Ok(1)))
}
