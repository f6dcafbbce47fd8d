//! `speed_cut_<x>[_te]`, PACE-like: cut the chunk at the first low-speed
//! point, where the predicted joint speed `|a[t] - a[t-1]|_1` drops below
//! x (never before [`super::MIN_CUT`] steps; the whole chunk when none).
//! It reads selector-core's chunk features, so the MCU could run it.

use std::any::Any;

use anyhow::Result;
use selector_core::chunk::features::speed;
use selector_core::chunk::Row;

use super::{first_cut, CutParams};
use crate::policy::episode::Strategy;
use crate::policy::name::{PolicyRule, Setup, Traits};
use crate::policy::registry::Family;

/// The family.
pub const FAMILY: Family = Family {
    pattern: "speed_cut_<x>[_te]",
    takes_file: false,
    summary: "cut each chunk where the predicted joint speed first drops below x (PACE-like)",
    parse: |name| CutParams::parse(name, "speed_cut_", SpeedCut),
};

/// The speed cut.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedCut(pub CutParams);

/// k' for `chunk` with threshold `x`, in 1..=K.
pub fn cut(x: f32, chunk: &[Row]) -> usize {
    let k_max = chunk.len();
    (first_cut(k_max)..k_max).find(|&t| speed(chunk, t) < x).unwrap_or(k_max).clamp(1, k_max)
}

impl PolicyRule for SpeedCut {
    fn traits(&self) -> Traits {
        self.0.traits()
    }

    fn build(&self, setup: &Setup<'_>) -> Result<Box<dyn Strategy>> {
        let x = self.0.threshold;
        self.0.runner(setup, false, move |q| Ok(cut(x, &q.chunk)))
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_chunks::chunk;
    use super::*;

    #[test]
    fn speed_cut_stops_at_the_first_slow_point_after_the_minimum() {
        // 12 arm joints x 0.1 = 1.2 per step, slowing to 0 from step 40; a slow point at 5 is too early.
        let c = chunk(|t| if t == 5 || t >= 40 { 0.0 } else { 0.1 }, 1000);
        assert_eq!(cut(0.5, &c), 40);
        assert_eq!(cut(0.0, &c), 100, "nothing below 0: the whole chunk");
    }
}
