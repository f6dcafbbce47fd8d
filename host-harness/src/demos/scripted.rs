//! ACT's scripted waypoint policies for both tasks (times in control steps).

use super::plan::{quat_axis_angle, quat_mul, ArmPlan, BimanualPlan, Waypoint};
use crate::sim::ee::Pose;
use crate::sim::task::Task;

/// Transfer: where the arms meet to hand the cube over.
pub const TRANSFER_MEET: [f64; 3] = [0.0, 0.5, 0.25];
/// Insertion: where the arms bring the peg and the socket together.
pub const INSERTION_MEET: [f64; 3] = [0.0, 0.5, 0.15];
/// Insertion: extra height of the right (peg) side at the meeting point.
pub const INSERTION_RIGHT_LIFT: f64 = 0.00715;

fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// The scripted plan of `task` from the start mocap poses and the object
/// qpos (7 per object).
///
/// # Panics
/// Panics when `objects` is shorter than the task's object qpos.
pub fn scripted_plan(task: Task, left_start: Pose, right_start: Pose, objects: &[f64]) -> BimanualPlan {
    assert!(objects.len() >= task.object_qpos_len(), "object qpos too short for {task}");
    let wp = Waypoint::new;
    let start_l = wp(0.0, left_start.pos, left_start.quat, 0.0);
    let start_r = wp(0.0, right_start.pos, right_start.quat, 0.0);
    match task {
        Task::TransferCube => {
            let cube = [objects[0], objects[1], objects[2]];
            let meet = TRANSFER_MEET;
            let pick_quat = quat_mul(right_start.quat, quat_axis_angle([0.0, 1.0, 0.0], -60.0));
            let meet_left_quat = quat_axis_angle([1.0, 0.0, 0.0], 90.0);
            let identity = [1.0, 0.0, 0.0, 0.0];
            let left = vec![
                start_l,
                wp(100.0, add(meet, [-0.1, 0.0, -0.02]), meet_left_quat, 1.0),
                wp(260.0, add(meet, [0.02, 0.0, -0.02]), meet_left_quat, 1.0),
                wp(310.0, add(meet, [0.02, 0.0, -0.02]), meet_left_quat, 0.0),
                wp(360.0, add(meet, [-0.1, 0.0, -0.02]), identity, 0.0),
                wp(400.0, add(meet, [-0.1, 0.0, -0.02]), identity, 0.0),
            ];
            let right = vec![
                start_r,
                wp(90.0, add(cube, [0.0, 0.0, 0.08]), pick_quat, 1.0),
                wp(130.0, add(cube, [0.0, 0.0, -0.015]), pick_quat, 1.0),
                wp(170.0, add(cube, [0.0, 0.0, -0.015]), pick_quat, 0.0),
                wp(200.0, add(meet, [0.05, 0.0, 0.0]), pick_quat, 0.0),
                wp(220.0, meet, pick_quat, 0.0),
                wp(310.0, meet, pick_quat, 1.0),
                wp(360.0, add(meet, [0.1, 0.0, 0.0]), pick_quat, 1.0),
                wp(400.0, add(meet, [0.1, 0.0, 0.0]), pick_quat, 1.0),
            ];
            BimanualPlan { left: ArmPlan { waypoints: left }, right: ArmPlan { waypoints: right } }
        }
        Task::Insertion => {
            let peg = [objects[0], objects[1], objects[2]];
            let socket = [objects[7], objects[8], objects[9]];
            let meet = INSERTION_MEET;
            let lift = INSERTION_RIGHT_LIFT;
            let left_quat = quat_mul(left_start.quat, quat_axis_angle([0.0, 1.0, 0.0], 60.0));
            let right_quat = quat_mul(right_start.quat, quat_axis_angle([0.0, 1.0, 0.0], -60.0));
            let left = vec![
                start_l,
                wp(120.0, add(socket, [0.0, 0.0, 0.08]), left_quat, 1.0),
                wp(170.0, add(socket, [0.0, 0.0, -0.03]), left_quat, 1.0),
                wp(220.0, add(socket, [0.0, 0.0, -0.03]), left_quat, 0.0),
                wp(285.0, add(meet, [-0.1, 0.0, 0.0]), left_quat, 0.0),
                wp(340.0, add(meet, [-0.05, 0.0, 0.0]), left_quat, 0.0),
                wp(400.0, add(meet, [-0.05, 0.0, 0.0]), left_quat, 0.0),
            ];
            let right = vec![
                start_r,
                wp(120.0, add(peg, [0.0, 0.0, 0.08]), right_quat, 1.0),
                wp(170.0, add(peg, [0.0, 0.0, -0.03]), right_quat, 1.0),
                wp(220.0, add(peg, [0.0, 0.0, -0.03]), right_quat, 0.0),
                wp(285.0, add(meet, [0.1, 0.0, lift]), right_quat, 0.0),
                wp(340.0, add(meet, [0.05, 0.0, lift]), right_quat, 0.0),
                wp(400.0, add(meet, [0.05, 0.0, lift]), right_quat, 0.0),
            ];
            BimanualPlan { left: ArmPlan { waypoints: left }, right: ArmPlan { waypoints: right } }
        }
    }
}
