//! Random link faults: frames dropped or corrupted, independently in both
//! directions, from a seeded generator (the link tests' fault injection).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Random link faults, applied independently in both directions.
#[derive(Debug, Clone, Copy, Default)]
pub struct FaultInjection {
    /// Probability that a frame is dropped whole.
    pub drop_frame: f64,
    /// Probability that a frame gets one random byte replaced.
    pub corrupt_frame: f64,
    /// Seed of the fault RNG.
    pub seed: u64,
}

/// The fault injector of one direction: counts what it dropped and corrupted.
pub(crate) struct Fault {
    cfg: FaultInjection,
    state: u64,
    pub(crate) dropped: Arc<AtomicU64>,
    pub(crate) corrupted: Arc<AtomicU64>,
}

impl Fault {
    pub(crate) fn new(cfg: FaultInjection, salt: u64) -> Self {
        let state = (cfg.seed ^ salt).wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
        Fault { cfg, state, dropped: Arc::default(), corrupted: Arc::default() }
    }
    fn uniform(&mut self) -> f64 {
        self.state ^= self.state << 13;
        self.state ^= self.state >> 7;
        self.state ^= self.state << 17;
        (self.state >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Applies faults to one delimited frame; None means dropped.
    pub(crate) fn apply(&mut self, mut frame: Vec<u8>) -> Option<Vec<u8>> {
        if self.cfg.drop_frame > 0.0 && self.uniform() < self.cfg.drop_frame {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return None;
        }
        if self.cfg.corrupt_frame > 0.0 && self.uniform() < self.cfg.corrupt_frame && frame.len() > 1 {
            let at = (self.uniform() * (frame.len() - 1) as f64) as usize;
            frame[at] = frame[at].wrapping_add(1 + (self.uniform() * 254.0) as u8);
            self.corrupted.fetch_add(1, Ordering::Relaxed);
        }
        Some(frame)
    }
}
