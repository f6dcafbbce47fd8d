//! `gripper_cut_<x>[_te]`: cut the chunk right after the predicted gripper
//! command changes by more than x between two steps (summed over both
//! grippers), so that a grasp or release is re-planned from what happened.

use std::any::Any;

use anyhow::Result;
use selector_core::chunk::features::gripper_change;
use selector_core::chunk::Row;

use super::{first_cut, CutParams};
use crate::policy::episode::Strategy;
use crate::policy::name::{PolicyRule, Setup, Traits};
use crate::policy::registry::Family;

/// The family.
pub const FAMILY: Family = Family {
    pattern: "gripper_cut_<x>[_te]",
    takes_file: false,
    summary: "cut each chunk right after the predicted gripper command changes by more than x",
    parse: |name| CutParams::parse(name, "gripper_cut_", GripperCut),
};

/// The gripper cut.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperCut(pub CutParams);

/// k' for `chunk` with threshold `x`, in 1..=K: the step after the change.
pub fn cut(x: f32, chunk: &[Row]) -> usize {
    let k_max = chunk.len();
    (first_cut(k_max).saturating_sub(1).max(1)..k_max)
        .find(|&t| gripper_change(chunk, t - 1, t) > x)
        .map_or(k_max, |t| t + 1)
        .clamp(1, k_max)
}

impl PolicyRule for GripperCut {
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
    fn gripper_cut_comes_right_after_the_change() {
        let c = chunk(|_| 0.01, 60);
        assert_eq!(cut(0.5, &c), 61);
        let early = chunk(|_| 0.01, 3);
        assert_eq!(cut(0.5, &early), 100, "a change before the minimum is not a cut");
    }
}
