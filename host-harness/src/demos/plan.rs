//! Piecewise-linear end-effector plans: waypoints per arm, interpolated in
//! time (positions linearly, quaternions component-wise, as ACT does).

use crate::sim::ee::{EeAction, Pose};

/// One waypoint of one arm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Waypoint {
    /// Control step at which the arm is at this waypoint.
    pub t: f64,
    /// Mocap position (m).
    pub pos: [f64; 3],
    /// Mocap orientation (w first).
    pub quat: [f64; 4],
    /// Gripper, 0 closed .. 1 open.
    pub gripper: f64,
}

impl Waypoint {
    /// A waypoint at step `t`.
    pub fn new(t: f64, pos: [f64; 3], quat: [f64; 4], gripper: f64) -> Self {
        Self { t, pos, quat, gripper }
    }
}

/// The waypoints of one arm, in increasing time.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmPlan {
    /// Waypoints sorted by `t`; the first is at `t = 0`.
    pub waypoints: Vec<Waypoint>,
}

fn lerp<const N: usize>(a: [f64; N], b: [f64; N], f: f64) -> [f64; N] {
    std::array::from_fn(|i| a[i] + (b[i] - a[i]) * f)
}

impl ArmPlan {
    /// Pose and gripper at step `t`: linear between the surrounding
    /// waypoints, held before the first and after the last.
    pub fn at(&self, t: f64) -> (Pose, f64) {
        let w = &self.waypoints;
        let first = w.first().expect("a plan has at least one waypoint");
        let as_pose = |p: &Waypoint| (Pose { pos: p.pos, quat: p.quat }, p.gripper);
        if t <= first.t {
            return as_pose(first);
        }
        for pair in w.windows(2) {
            let (a, b) = (&pair[0], &pair[1]);
            if t <= b.t {
                let f = if b.t > a.t { (t - a.t) / (b.t - a.t) } else { 1.0 };
                let pose = Pose { pos: lerp(a.pos, b.pos, f), quat: lerp(a.quat, b.quat, f) };
                return (pose, a.gripper + (b.gripper - a.gripper) * f);
            }
        }
        as_pose(w.last().expect("non-empty"))
    }

    /// Time of the last waypoint.
    pub fn end(&self) -> f64 {
        self.waypoints.last().map_or(0.0, |w| w.t)
    }
}

/// Plans for both arms.
#[derive(Clone, Debug, PartialEq)]
pub struct BimanualPlan {
    /// Left arm.
    pub left: ArmPlan,
    /// Right arm.
    pub right: ArmPlan,
}

impl BimanualPlan {
    /// The end-effector action at control step `t`.
    pub fn action(&self, t: f64) -> EeAction {
        let (left, left_gripper) = self.left.at(t);
        let (right, right_gripper) = self.right.at(t);
        EeAction { left, right, left_gripper, right_gripper }
    }
}

/// Hamilton product `a * b` of quaternions (w first).
pub fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

/// Quaternion (w first) of a rotation by `degrees` about the unit `axis`.
pub fn quat_axis_angle(axis: [f64; 3], degrees: f64) -> [f64; 4] {
    let half = degrees.to_radians() / 2.0;
    let s = half.sin();
    [half.cos(), axis[0] * s, axis[1] * s, axis[2] * s]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_between_waypoints() {
        let id = [1.0, 0.0, 0.0, 0.0];
        let plan = ArmPlan {
            waypoints: vec![Waypoint::new(0.0, [0.0; 3], id, 0.0), Waypoint::new(10.0, [1.0, 2.0, 3.0], id, 1.0)],
        };
        let (pose, g) = plan.at(2.5);
        assert_eq!(pose.pos, [0.25, 0.5, 0.75]);
        assert_eq!(g, 0.25);
        assert_eq!(plan.at(50.0).0.pos, [1.0, 2.0, 3.0]);
        assert_eq!(plan.at(-1.0).1, 0.0);
    }

    #[test]
    fn quaternion_helpers() {
        let q = quat_axis_angle([0.0, 1.0, 0.0], -60.0);
        assert!((q[0] - 30f64.to_radians().cos()).abs() < 1e-12 && (q[2] + 0.5).abs() < 1e-12);
        let twice = quat_mul(q, q);
        let expect = quat_axis_angle([0.0, 1.0, 0.0], -120.0);
        for i in 0..4 {
            assert!((twice[i] - expect[i]).abs() < 1e-12);
        }
    }
}
