//! `temporal_ensemble`: ACT's temporal ensembling. A query every step,
//! each target the ensemble of every chunk covering the step: `fixed_k1`
//! over the exact ensembled buffer, the one ensembling implementation.
//!
//! Under latency d: a query on each chunk's arrival, so every d steps (as
//! often as the one engine allows), each chunk joining the ensemble at the
//! steps its query was for.

use std::any::Any;
use std::sync::Arc;

use anyhow::Result;
use selector_core::Execution;

use crate::execution::ChunkStream;
use crate::policy::chunk_loop::Looped;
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
        // Under latency: a query as often as the one engine allows (each on
        // the previous chunk's arrival), every chunk in the ensemble.
        let runner = setup.runner(ChunkStream::exact(Execution::Ensembled, setup.ensemble_m)?);
        Ok(Box::new(Looped::new(runner, false, |_| Ok(1))))
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}
