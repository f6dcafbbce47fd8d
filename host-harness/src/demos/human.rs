//! The human-proxy generator: ACT's scripted plan made less regular, as a
//! stand-in for the human teleoperation datasets that cannot be downloaded
//! here. It is not human data; every report must call it "human-proxy".
//!
//! From one seed it applies, in this order:
//! 1. occasionally a missed grasp: one grasp closes on air
//!    [`HumanProxyParams::miss_height_m`] above the object, reopens, goes
//!    down and grasps again;
//! 2. per-segment timing jitter on a time line shared by both arms (so the
//!    hand-over and the insertion stay coordinated);
//! 3. occasional hesitations (both arms pause);
//! 4. a uniform time compression if the result would outrun the episode;
//! 5. smooth per-arm end-effector position noise from an Ornstein–Uhlenbeck
//!    process.

use anyhow::{ensure, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr_free::standard_normal;
use serde::{Deserialize, Serialize};

use super::plan::{ArmPlan, BimanualPlan, Waypoint};
use crate::sim::task::Task;

/// Parameters of the human-proxy generator; stored in dataset metadata.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HumanProxyParams {
    /// Each segment of the shared time line is scaled by U[1 - j, 1 + j].
    pub timing_jitter: f64,
    /// Stationary standard deviation of the OU position noise per axis (m).
    pub ou_sigma_m: f64,
    /// Correlation time of the OU noise (control steps).
    pub ou_tau_steps: f64,
    /// Probability that the arms pause at a given waypoint time.
    pub hesitation_prob: f64,
    /// Pause length range (control steps).
    pub hesitation_steps: (usize, usize),
    /// Probability that an episode has one missed grasp and a re-grasp.
    pub missed_grasp_prob: f64,
    /// How far above the grasp height the missed grasp closes (m).
    pub miss_height_m: f64,
    /// Steps the re-grasp adds (reopen, descend, close), split in thirds.
    pub regrasp_steps: usize,
}

impl Default for HumanProxyParams {
    fn default() -> Self {
        Self {
            timing_jitter: 0.2,
            ou_sigma_m: 0.01,
            ou_tau_steps: 25.0,
            hesitation_prob: 0.1,
            hesitation_steps: (5, 25),
            missed_grasp_prob: 0.2,
            miss_height_m: 0.04,
            regrasp_steps: 54,
        }
    }
}

impl HumanProxyParams {
    /// Checks the ranges.
    ///
    /// # Errors
    /// Fails on a probability outside [0, 1], a jitter outside [0, 1), a
    /// negative or non-finite size, or an empty pause range.
    pub fn validate(&self) -> Result<()> {
        ensure!(
            (0.0..1.0).contains(&self.timing_jitter),
            "timing_jitter must be in [0, 1), got {}",
            self.timing_jitter
        );
        ensure!(self.ou_sigma_m.is_finite() && self.ou_sigma_m >= 0.0, "ou_sigma_m must be >= 0");
        ensure!(self.ou_tau_steps.is_finite() && self.ou_tau_steps >= 1.0, "ou_tau_steps must be >= 1");
        for (name, p) in [("hesitation_prob", self.hesitation_prob), ("missed_grasp_prob", self.missed_grasp_prob)] {
            ensure!((0.0..=1.0).contains(&p), "{name} must be in [0, 1], got {p}");
        }
        ensure!(self.hesitation_steps.0 <= self.hesitation_steps.1, "hesitation_steps range is empty");
        ensure!(self.miss_height_m.is_finite() && self.miss_height_m >= 0.0, "miss_height_m must be >= 0");
        Ok(())
    }
}

/// Index of the waypoint where the gripper finishes closing on the object,
/// and which arm: (is_left, index). Transfer: the right arm's first close;
/// insertion: either arm, chosen by `pick_left`.
fn grasp_waypoint(task: Task, plan: &BimanualPlan, pick_left: bool) -> (bool, usize) {
    let left = match task {
        Task::TransferCube => false,
        Task::Insertion => pick_left,
    };
    let arm = if left { &plan.left } else { &plan.right };
    // First waypoint that closes the gripper after it was open.
    let idx = arm
        .waypoints
        .windows(2)
        .position(|w| w[0].gripper > 0.5 && w[1].gripper < 0.5)
        .map(|i| i + 1)
        .expect("scripted plans close each grasping gripper once");
    (left, idx)
}

/// Inserts a missed grasp before the grasp at `idx` of `arm` and shifts the
/// later waypoints of both arms by `extra` steps.
fn insert_missed_grasp(plan: &mut BimanualPlan, left: bool, idx: usize, miss_height: f64, extra: usize) {
    let extra = extra as f64;
    let arm = if left { &mut plan.left } else { &mut plan.right };
    let approach = arm.waypoints[idx - 1];
    let grasp = arm.waypoints[idx];
    let grasp_t = grasp.t;
    let high = |w: Waypoint| Waypoint { pos: [w.pos[0], w.pos[1], w.pos[2] + miss_height], ..w };
    let third = extra / 3.0;
    let missed = [
        // The descent stops short; the close catches nothing.
        Waypoint { t: approach.t, ..high(approach) },
        Waypoint { t: grasp_t, ..high(grasp) },
        // Reopen, go down, close again.
        Waypoint { t: grasp_t + third, gripper: 1.0, ..high(grasp) },
        Waypoint { t: grasp_t + 2.0 * third, gripper: 1.0, ..approach },
        Waypoint { t: grasp_t + extra, ..grasp },
    ];
    let later: Vec<Waypoint> = arm.waypoints[idx + 1..].iter().map(|w| Waypoint { t: w.t + extra, ..*w }).collect();
    arm.waypoints.truncate(idx - 1);
    arm.waypoints.extend_from_slice(&missed);
    arm.waypoints.extend(later);
    let other = if left { &mut plan.right } else { &mut plan.left };
    for w in &mut other.waypoints {
        if w.t > grasp_t {
            w.t += extra;
        }
    }
}

/// A monotone map from new time to plan time, as knots `(new, plan)`.
fn warp_knots(knot_times: &[f64], rng: &mut ChaCha8Rng, p: &HumanProxyParams, budget: f64) -> Vec<(f64, f64)> {
    let mut knots = vec![(0.0, knot_times[0])];
    let mut now = 0.0;
    for pair in knot_times.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        if rng.gen_bool(p.hesitation_prob) {
            now += rng.gen_range(p.hesitation_steps.0..=p.hesitation_steps.1) as f64;
            knots.push((now, a));
        }
        let scale =
            if p.timing_jitter > 0.0 { rng.gen_range(1.0 - p.timing_jitter..=1.0 + p.timing_jitter) } else { 1.0 };
        now += (b - a) * scale;
        knots.push((now, b));
    }
    if now > budget {
        let squeeze = budget / now;
        for k in &mut knots {
            k.0 *= squeeze;
        }
    }
    knots
}

/// Plan time at new time `t` through the knots (held past the last knot).
fn plan_time(knots: &[(f64, f64)], t: f64) -> f64 {
    for pair in knots.windows(2) {
        let ((n0, p0), (n1, p1)) = (pair[0], pair[1]);
        if t <= n1 {
            return if n1 > n0 { p0 + (p1 - p0) * (t - n0) / (n1 - n0) } else { p1 };
        }
    }
    knots.last().map_or(0.0, |k| k.1)
}

/// Builds a human-proxy plan for an episode of `len` steps from the
/// scripted `plan`, and the per-step OU position offsets `[left, right]`.
/// The result is a dense plan (one waypoint per step).
pub fn humanize(
    task: Task,
    plan: &BimanualPlan,
    len: usize,
    seed: u64,
    p: &HumanProxyParams,
) -> (BimanualPlan, Vec<[[f64; 3]; 2]>) {
    // A separate stream from the object-pose sampler's.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x4855_4d41_4e50_5258);
    let mut plan = plan.clone();
    if rng.gen_bool(p.missed_grasp_prob) {
        let pick_left = rng.gen_bool(0.5);
        let (left, idx) = grasp_waypoint(task, &plan, pick_left);
        insert_missed_grasp(&mut plan, left, idx, p.miss_height_m, p.regrasp_steps);
    }
    let mut times: Vec<f64> = plan.left.waypoints.iter().chain(&plan.right.waypoints).map(|w| w.t).collect();
    times.sort_by(f64::total_cmp);
    times.dedup();
    // Keep a few steps at the end so the final state is held.
    let budget = (len as f64 - 10.0).max(1.0);
    let knots = warp_knots(&times, &mut rng, p, budget);

    let dense = |arm: &ArmPlan| ArmPlan {
        waypoints: (0..=len)
            .map(|t| {
                let (pose, g) = arm.at(plan_time(&knots, t as f64));
                Waypoint::new(t as f64, pose.pos, pose.quat, g)
            })
            .collect(),
    };
    let dense_plan = BimanualPlan { left: dense(&plan.left), right: dense(&plan.right) };

    let decay = 1.0 / p.ou_tau_steps;
    let kick = p.ou_sigma_m * (2.0 * decay - decay * decay).sqrt();
    let mut state = [[0.0; 3]; 2];
    let mut offsets = Vec::with_capacity(len);
    for _ in 0..len {
        offsets.push(state);
        for arm in &mut state {
            for v in arm.iter_mut() {
                *v = (1.0 - decay) * *v + kick * standard_normal(&mut rng);
            }
        }
    }
    (dense_plan, offsets)
}

/// A standard normal sample without the `rand_distr` crate.
mod rand_distr_free {
    use rand::Rng;

    /// Box–Muller transform of two uniform samples.
    pub fn standard_normal<R: Rng>(rng: &mut R) -> f64 {
        let u1: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
        let u2: f64 = rng.gen();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::demos::scripted::scripted_plan;
    use crate::sim::ee::{Pose, LEFT_MOCAP_START, RIGHT_MOCAP_START};

    fn plan(task: Task) -> (BimanualPlan, Vec<f64>) {
        let id = [1.0, 0.0, 0.0, 0.0];
        let objects = task.sample_object_poses(3);
        let l = Pose { pos: LEFT_MOCAP_START, quat: id };
        let r = Pose { pos: RIGHT_MOCAP_START, quat: id };
        (scripted_plan(task, l, r, &objects), objects)
    }

    #[test]
    fn ou_noise_has_the_requested_scale_and_is_smooth() {
        let (p, _) = plan(Task::TransferCube);
        let params = HumanProxyParams::default();
        let mut sq = 0.0;
        let mut step_sq = 0.0;
        let mut n = 0.0;
        for seed in 0..40 {
            let (_, offsets) = humanize(Task::TransferCube, &p, 400, seed, &params);
            for w in offsets[100..].windows(2) {
                sq += w[1][0][0] * w[1][0][0];
                step_sq += (w[1][0][0] - w[0][0][0]).powi(2);
                n += 1.0;
            }
        }
        let sd = (sq / n).sqrt();
        assert!((0.007..0.013).contains(&sd), "OU stationary sd {sd} should be about 0.01 m");
        // White noise would give sqrt(2) sd; OU with tau = 25 gives about 0.28 sd.
        assert!((step_sq / n).sqrt() < 0.4 * sd, "consecutive offsets must be correlated");
    }

    #[test]
    fn missed_grasp_closes_above_then_regrasps() {
        let (mut p, _) = plan(Task::TransferCube);
        let grasp_z = p.right.waypoints[3].pos[2];
        let (left, idx) = grasp_waypoint(Task::TransferCube, &p, false);
        assert!(!left);
        insert_missed_grasp(&mut p, false, idx, 0.04, 54);
        let closes: Vec<&Waypoint> =
            p.right.waypoints.windows(2).filter(|w| w[0].gripper > 0.5 && w[1].gripper < 0.5).map(|w| &w[1]).collect();
        assert_eq!(closes.len(), 2, "a missed grasp and a re-grasp");
        assert!((closes[0].pos[2] - grasp_z - 0.04).abs() < 1e-12);
        assert!((closes[1].pos[2] - grasp_z).abs() < 1e-12);
        // The left arm's hand-over waits for the re-grasp.
        assert_eq!(p.left.waypoints.last().unwrap().t, 454.0);
    }

    #[test]
    fn warped_plan_fits_the_episode_and_is_reproducible() {
        let (p, _) = plan(Task::Insertion);
        let params = HumanProxyParams { missed_grasp_prob: 1.0, hesitation_prob: 0.5, ..HumanProxyParams::default() };
        let (a, oa) = humanize(Task::Insertion, &p, 500, 9, &params);
        let (b, ob) = humanize(Task::Insertion, &p, 500, 9, &params);
        assert_eq!((&a, &oa), (&b, &ob));
        assert_eq!(a.left.waypoints.len(), 501);
        // The final scripted pose is reached before the episode ends.
        let last = p.left.waypoints.last().unwrap().pos;
        assert_eq!(a.left.at(495.0).0.pos, last);
        assert!(params.validate().is_ok());
        assert!(HumanProxyParams { timing_jitter: 1.5, ..params }.validate().is_err());
    }
}
