//! Decisions inside a chunk: an event-triggered re-query.
//!
//! A selector fixes k' when the chunk arrives, before anything more is seen.
//! The MCU, though, reads the joints at every control step. This trigger
//! cuts the running chunk short when what it measures says the plan is
//! stale: the **tracking error** (measured joints minus the target the
//! servos were sent) has changed, on some joint, by more than a threshold
//! since the chunk's first step. A contact, a slip or a blocked gripper
//! changes it; smooth tracking of the plan, whose lag is already in the
//! baseline, changes it little.
//!
//! All arithmetic is subtractions, absolute values and comparisons, so the
//! host and the Cortex-M4F decide on the same step.

use super::Row;
use crate::error::Error;
use crate::link::ACTION_DIM;

/// The largest change of the tracking error since the chunk's first step:
/// `max_j |(measured_j - sent_j) - baseline_j|`.
pub fn deviation(sent: &Row, measured: &Row, baseline: &Row) -> f32 {
    let mut worst = 0.0f32;
    for j in 0..ACTION_DIM {
        let change = ((measured[j] - sent[j]) - baseline[j]).abs();
        if change > worst {
            worst = change;
        }
    }
    worst
}

/// The stale-plan trigger of one running chunk.
#[derive(Debug, Clone)]
pub struct StaleTrigger {
    threshold: f32,
    min_steps: u16,
    /// Tracking error after the chunk's first step.
    baseline: Option<Row>,
    /// Steps of the current chunk run so far.
    steps: u16,
}

impl StaleTrigger {
    /// A trigger that fires when the tracking error has changed by more
    /// than `threshold` (joint units: rad, normalised gripper), never
    /// before `min_steps` steps of a chunk have run.
    ///
    /// # Errors
    /// [`Error::InvalidTriggerThreshold`] unless `threshold` is finite and >= 0.
    pub fn new(threshold: f32, min_steps: u16) -> Result<Self, Error> {
        if !(threshold.is_finite() && threshold >= 0.0) {
            return Err(Error::InvalidTriggerThreshold);
        }
        Ok(StaleTrigger { threshold, min_steps: min_steps.max(1), baseline: None, steps: 0 })
    }

    /// A new chunk starts: its first step sets the baseline.
    pub fn start_chunk(&mut self) {
        self.baseline = None;
        self.steps = 0;
    }

    /// One control step of the running chunk ran: the servos were `sent`
    /// a target and the joints then read `measured`. True when the plan is
    /// stale and ACT should be queried before the next step.
    ///
    /// # Errors
    /// [`Error::NonFiniteInput`] (the joint index) when a measured or sent
    /// value is NaN or infinite; the trigger is then unchanged.
    pub fn step(&mut self, sent: &Row, measured: &Row) -> Result<bool, Error> {
        for j in 0..ACTION_DIM {
            if !(sent[j].is_finite() && measured[j].is_finite()) {
                return Err(Error::NonFiniteInput { index: j });
            }
        }
        self.steps = self.steps.saturating_add(1);
        let baseline = match self.baseline {
            Some(b) => b,
            None => {
                let mut b = [0.0f32; ACTION_DIM];
                for j in 0..ACTION_DIM {
                    b[j] = measured[j] - sent[j];
                }
                self.baseline = Some(b);
                return Ok(false);
            }
        };
        Ok(self.steps >= self.min_steps && deviation(sent, measured, &baseline) > self.threshold)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The servo lags its target by `lag` on every joint.
    fn lagging(target: f32, lag: f32) -> (Row, Row) {
        ([target; ACTION_DIM], [target - lag; ACTION_DIM])
    }

    #[test]
    fn steady_tracking_never_fires_and_a_contact_does_after_the_minimum() {
        let mut t = StaleTrigger::new(0.05, 5).unwrap();
        t.start_chunk();
        for i in 0..20 {
            let (sent, measured) = lagging(i as f32 * 0.1, 0.02);
            assert!(!t.step(&sent, &measured).unwrap(), "constant lag is the plan, step {i}");
        }
        // A joint is blocked: its error grows by 0.06.
        let (sent, mut measured) = lagging(2.0, 0.02);
        measured[3] -= 0.06;
        assert!(t.step(&sent, &measured).unwrap());

        // The same event within the first min_steps steps of a chunk does not fire.
        t.start_chunk();
        let (sent, measured) = lagging(0.0, 0.02);
        assert!(!t.step(&sent, &measured).unwrap());
        let mut blocked = measured;
        blocked[13] -= 0.5;
        for _ in 2..5 {
            assert!(!t.step(&sent, &blocked).unwrap());
        }
        assert!(t.step(&sent, &blocked).unwrap(), "step 5 may fire");
    }

    #[test]
    fn a_new_chunk_takes_the_error_it_starts_with_as_its_baseline() {
        let mut t = StaleTrigger::new(0.05, 1).unwrap();
        t.start_chunk();
        let (sent, measured) = lagging(1.0, 0.3); // a gripper held open by an object
        assert!(!t.step(&sent, &measured).unwrap());
        assert!(!t.step(&sent, &measured).unwrap());
        assert_eq!(deviation(&sent, &measured, &[-0.3; ACTION_DIM]), 0.0);
    }

    #[test]
    fn bad_thresholds_and_non_finite_joints_are_errors() {
        assert_eq!(StaleTrigger::new(f32::NAN, 5).unwrap_err(), Error::InvalidTriggerThreshold);
        assert_eq!(StaleTrigger::new(-1.0, 5).unwrap_err(), Error::InvalidTriggerThreshold);
        let mut t = StaleTrigger::new(0.1, 1).unwrap();
        let (sent, mut measured) = lagging(0.0, 0.0);
        measured[7] = f32::NAN;
        assert_eq!(t.step(&sent, &measured), Err(Error::NonFiniteInput { index: 7 }));
        let (sent, measured) = lagging(0.0, 0.0);
        assert!(!t.step(&sent, &measured).unwrap(), "the failed step left no baseline");
    }
}
