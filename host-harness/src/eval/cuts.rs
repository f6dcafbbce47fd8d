//! The training-free cut rules of [`CutRule`]: where each cuts a chunk.
//! The speed and gripper tests use selector-core's chunk features, so the
//! same numbers could run on the MCU.

use selector_core::chunk::features::{gripper_change, speed};
use selector_core::chunk::Row;

use super::schema::{CutRule, MIN_CUT};

/// k' for `chunk` under `rule` with `threshold`; `spread` (one value per
/// step) is needed by the uncertainty cut only. Always in 1..=K.
pub fn cut(rule: CutRule, threshold: f32, chunk: &[Row], spread: Option<&[f32]>) -> usize {
    let k_max = chunk.len();
    let first = MIN_CUT.min(k_max.saturating_sub(1)).max(1);
    let found = match rule {
        CutRule::Speed => (first..k_max).find(|&t| speed(chunk, t) < threshold),
        CutRule::Gripper => (first.saturating_sub(1).max(1)..k_max)
            .find(|&t| gripper_change(chunk, t - 1, t) > threshold)
            .map(|t| t + 1),
        CutRule::Uncertainty => spread.and_then(|s| (first..k_max.min(s.len())).find(|&t| s[t] > threshold)),
    };
    found.unwrap_or(k_max).clamp(1, k_max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Joints move by `v[t]` per step; the grippers jump at `grip_at`.
    fn chunk(v: impl Fn(usize) -> f32, grip_at: usize) -> Vec<Row> {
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

    #[test]
    fn speed_cut_stops_at_the_first_slow_point_after_the_minimum() {
        // 12 arm joints x 0.1 = 1.2 per step, slowing to 0 from step 40; a slow point at 5 is too early.
        let c = chunk(|t| if t == 5 || t >= 40 { 0.0 } else { 0.1 }, 1000);
        assert_eq!(cut(CutRule::Speed, 0.5, &c, None), 40);
        assert_eq!(cut(CutRule::Speed, 0.0, &c, None), 100, "nothing below 0: the whole chunk");
    }

    #[test]
    fn gripper_cut_comes_right_after_the_change() {
        let c = chunk(|_| 0.01, 60);
        assert_eq!(cut(CutRule::Gripper, 0.5, &c, None), 61);
        let early = chunk(|_| 0.01, 3);
        assert_eq!(cut(CutRule::Gripper, 0.5, &early, None), 100, "a change before the minimum is not a cut");
    }

    #[test]
    fn uncertainty_cut_stops_where_the_spread_first_exceeds_the_threshold() {
        let c = chunk(|_| 0.01, 1000);
        let spread: Vec<f32> = (0..100).map(|t| t as f32 / 100.0).collect();
        assert_eq!(cut(CutRule::Uncertainty, 0.25, &c, Some(&spread)), 26);
        assert_eq!(cut(CutRule::Uncertainty, 0.001, &c, Some(&spread)), MIN_CUT);
        assert_eq!(cut(CutRule::Uncertainty, 5.0, &c, Some(&spread)), 100);
    }
}
