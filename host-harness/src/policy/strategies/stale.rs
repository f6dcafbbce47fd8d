//! `stale_cut_<x>_k<N>[_te]`, the stale-plan trigger: at most N actions per
//! chunk, cut earlier when the measured tracking error has changed by more
//! than x since the chunk began (selector-core's `chunk::stale`; never
//! before [`super::MIN_CUT`] steps). An event-triggered re-query that
//! needs no training. `stale_mcu_cut_<x>_k<N>[_te]` runs the same trigger
//! on the firmware, which reads the joints sent with every Tick.
//!
//! Under latency d (host only, for now): the request goes out when the
//! trigger fires, or d steps before the N actions run out, and the chunk
//! runs on until the next arrives.

use std::any::Any;
use std::sync::Arc;

use anyhow::{ensure, Result};
use selector_core::chunk::stale::StaleTrigger;
use selector_core::limits::FIRMWARE_MAX_CHUNK;
use selector_core::Execution;

use super::firmware::{trigger_config, OnMcu};
use super::MIN_CUT;
use crate::execution::ChunkStream;
use crate::policy::chunk_loop::Looped;
use crate::policy::episode::Strategy;
use crate::policy::name::{
    count, split_execution, threshold, within_chunk, Decay, PolicyRule, SelectorSite, Setup, Traits,
};
use crate::policy::registry::Family;

/// The family on the host.
pub const FAMILY: Family = Family {
    pattern: "stale_cut_<x>_k<N>[_te]",
    takes_file: false,
    summary: "at most N actions a chunk, cut when the measured tracking error has changed by more than x",
    parse: |name| parse(name, "stale_cut_", SelectorSite::Host),
};

/// The family on the firmware.
pub const MCU_FAMILY: Family = Family {
    pattern: "stale_mcu_cut_<x>_k<N>[_te]",
    takes_file: false,
    summary: "the same trigger on the firmware under QEMU (--executor mcu renames stale_cut_ to this)",
    parse: |name| parse(name, "stale_mcu_cut_", SelectorSite::Mcu),
};

/// The stale-plan trigger over a fixed schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StaleCut {
    /// The trigger's threshold on the change of the tracking error.
    pub threshold: f32,
    /// The most actions a chunk runs.
    pub k: usize,
    /// Plain or ensembled.
    pub execution: Execution,
    /// Host or firmware.
    pub site: SelectorSite,
}

fn parse(name: &str, prefix: &str, site: SelectorSite) -> Option<Result<Arc<dyn PolicyRule>>> {
    let (base, execution) = split_execution(name);
    let rest = base.strip_prefix(prefix)?;
    let form = format!("{prefix}<x>_k<N>[_te]");
    Some((|| {
        let (x, k) = rest.rsplit_once("_k").ok_or_else(|| anyhow::anyhow!("bad policy {name}: expected {form}"))?;
        let (threshold, k) = (threshold(name, x)?, count(name, k, &form)?);
        Ok(Arc::new(StaleCut { threshold, k, execution, site }) as _)
    })())
}

impl PolicyRule for StaleCut {
    fn traits(&self) -> Traits {
        let decay = if self.execution == Execution::Ensembled { Decay::Flag } else { Decay::None };
        let on_mcu = self.site == SelectorSite::Mcu;
        Traits { execution: self.execution, fixed_k: None, chooses_k: true, selector: None, decay, on_mcu }
    }

    fn check(&self, chunk_len: usize) -> Result<()> {
        within_chunk("N", self.k, chunk_len)?;
        if self.site == SelectorSite::Mcu {
            ensure!(
                chunk_len == FIRMWARE_MAX_CHUNK,
                "the firmware runs a rule on chunks of {FIRMWARE_MAX_CHUNK} actions, ACT's has {chunk_len}"
            );
        }
        Ok(())
    }

    fn build(&self, setup: &Setup<'_>) -> Result<Box<dyn Strategy>> {
        self.check(setup.chunk_len)?;
        match self.site {
            SelectorSite::Host => {
                let trigger = StaleTrigger::new(self.threshold, MIN_CUT as u16)?;
                let stream = ChunkStream::exact(self.execution, setup.ensemble_m)?;
                // Under latency: the request goes out when the trigger fires
                // (or d steps before N actions), and the chunk runs on until
                // the next arrives.
                let runner = setup.runner(stream).with_trigger(Some(trigger));
                let k = self.k;
                Ok(Box::new(Looped::new(runner, false, move |_| Ok(k))))
            }
            SelectorSite::Mcu => {
                // The firmware without a selector image runs the trigger over
                // its fallback rule, ensembled when asked.
                // Under latency it asks ahead on its own clock, as the host's rule.
                let mut mcu = OnMcu::boot(None, "eval-stale", setup.console_log)?;
                let ensembled = self.execution == Execution::Ensembled;
                mcu.configure(trigger_config(u16::try_from(self.k)?, self.threshold, ensembled))?;
                Ok(Box::new(mcu.with_latency(setup.latency_steps)?.measured()))
            }
        }
    }

    fn mcu_name(&self, name: &str) -> Option<String> {
        name.strip_prefix("stale_cut_").map(|rest| format!("stale_mcu_cut_{rest}"))
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}
