//! The policy families, one file each, every one a
//! [`crate::policy::registry::Family`] line in the registry:
//!
//! * [`fixed`]: `fixed_k<N>[_te]`, the fixed schedules;
//! * [`temporal_ensemble`]: ACT's temporal ensembling;
//! * [`speed_cut`], [`gripper_cut`], [`uncertainty_cut`]: the training-free
//!   cut rules of the adaptive-horizon literature;
//! * [`stale`]: the stale-plan trigger, on the host and on the firmware;
//! * [`selector`]: the trained selector, on the host and on the firmware;
//! * [`lerobot_async`]: LeRobot's async client, a baseline under latency;
//! * [`oracle`]: the rollout oracle (evaluation only);
//! * [`firmware`]: the firmware in the loop, which the firmware forms of
//!   the trigger and the selector run on.
//!
//! The `_te` suffix of a rule is its execution mode (ensembled targets),
//! not another family.
//!
//! Under latency each rule's k' counts the actions run from a chunk's
//! arrival, and the loop requests the next chunk d steps before they run
//! out (see [`crate::policy::chunk_loop`]); a cut's k' is where it cuts.

pub mod firmware;
pub mod fixed;
pub mod gripper_cut;
pub mod lerobot_async;
pub mod oracle;
pub mod selector;
pub mod speed_cut;
pub mod stale;
pub mod temporal_ensemble;
pub mod uncertainty_cut;

use std::sync::Arc;

use anyhow::Result;
use selector_core::Execution;

use crate::execution::ChunkStream;
use crate::policy::chunk_loop::Looped;
use crate::policy::episode::{Query, Strategy};
use crate::policy::name::{split_execution, threshold, Decay, PolicyRule, Traits};
use crate::policy::Setup;

/// The shortest chunk a cut rule or the stale-plan trigger executes.
pub const MIN_CUT: usize = 10;

/// A cut rule's parameters: `<prefix><x>[_te]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CutParams {
    /// The rule's threshold x.
    pub threshold: f32,
    /// Plain or ensembled.
    pub execution: Execution,
}

impl CutParams {
    /// Reads `<prefix><x>[_te]` into a rule made by `make`.
    pub fn parse<R: PolicyRule>(
        name: &str,
        prefix: &str,
        make: fn(CutParams) -> R,
    ) -> Option<Result<Arc<dyn PolicyRule>>> {
        let (base, execution) = split_execution(name);
        let x = base.strip_prefix(prefix)?;
        Some(threshold(name, x).map(|threshold| Arc::new(make(CutParams { threshold, execution })) as _))
    }

    /// A cut rule's traits: it picks k' per chunk from the chunk alone.
    pub fn traits(&self) -> Traits {
        let decay = if self.execution == Execution::Ensembled { Decay::Flag } else { Decay::None };
        Traits { execution: self.execution, fixed_k: None, chooses_k: false, selector: None, decay, on_mcu: false }
    }

    /// The loop with `cut` picking each k' from the query.
    ///
    /// # Errors
    /// The decay `m` is not finite and >= 0.
    pub fn runner(
        &self,
        setup: &Setup<'_>,
        sampled: bool,
        cut: impl FnMut(&Query) -> Result<usize> + 'static,
    ) -> Result<Box<dyn Strategy>> {
        let runner = setup.runner(ChunkStream::exact(self.execution, setup.ensemble_m)?);
        Ok(Box::new(Looped::new(runner, sampled, cut)))
    }
}

/// The first step a cut may come at in a chunk of `k_max` actions.
pub fn first_cut(k_max: usize) -> usize {
    MIN_CUT.min(k_max.saturating_sub(1)).max(1)
}

#[cfg(test)]
pub(crate) mod test_chunks {
    use selector_core::chunk::Row;

    /// Joints move by `v(t)` per step; the grippers jump at `grip_at`.
    pub fn chunk(v: impl Fn(usize) -> f32, grip_at: usize) -> Vec<Row> {
        let mut pos = 0.0;
        (0..100)
            .map(|t| {
                pos += v(t);
                let mut row = [pos; 14];
                row[6] = if t >= grip_at { 1.0 } else { 0.0 };
                row[13] = row[6];
                row
            })
            .collect()
    }
}
