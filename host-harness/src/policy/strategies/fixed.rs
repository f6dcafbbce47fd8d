//! `fixed_k<N>`: the first N actions of every chunk (N = K is vanilla
//! ACT); `fixed_k<N>_te` runs them ensembled with the earlier chunks'
//! remainders. A query every N steps, whatever happens.
//!
//! Under latency d it requests d steps before its N actions (counted from
//! the chunk's arrival) run out, so the next chunk arrives as they do; a
//! chunk holds K − d actions from its arrival, so N > K − d starves the
//! robot for the rest (vanilla ACT waits d steps per chunk).

use std::any::Any;
use std::sync::Arc;

use anyhow::Result;
use selector_core::Execution;

use crate::execution::ChunkStream;
use crate::policy::chunk_loop::Looped;
use crate::policy::episode::Strategy;
use crate::policy::name::{count, split_execution, within_chunk, Decay, PolicyRule, Setup, Traits};
use crate::policy::registry::Family;

/// The family.
pub const FAMILY: Family = Family {
    pattern: "fixed_k<N>[_te]",
    takes_file: false,
    summary: "the first N actions of every chunk (N = 100 is vanilla ACT); _te ensembles them",
    parse,
};

/// A fixed schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fixed {
    /// Actions per chunk.
    pub k: usize,
    /// Plain or ensembled.
    pub execution: Execution,
}

fn parse(name: &str) -> Option<Result<Arc<dyn PolicyRule>>> {
    let (base, execution) = split_execution(name);
    let k = base.strip_prefix("fixed_k")?;
    Some(count(name, k, "fixed_k<N> or fixed_k<N>_te").map(|k| Arc::new(Fixed { k, execution }) as _))
}

impl PolicyRule for Fixed {
    fn traits(&self) -> Traits {
        let decay = if self.execution == Execution::Ensembled { Decay::Flag } else { Decay::None };
        Traits {
            execution: self.execution,
            fixed_k: Some(self.k),
            chooses_k: false,
            selector: None,
            decay,
            on_mcu: false,
        }
    }

    fn check(&self, chunk_len: usize) -> Result<()> {
        within_chunk("k", self.k, chunk_len)
    }

    fn build(&self, setup: &Setup<'_>) -> Result<Box<dyn Strategy>> {
        self.check(setup.chunk_len)?;
        let k = self.k;
        let runner = setup.runner(ChunkStream::exact(self.execution, setup.ensemble_m)?);
        Ok(Box::new(Looped::new(runner, false, move |_| Ok(k))))
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}
