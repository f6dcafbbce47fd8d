//! The two ALOHA tasks, their task ids, ACT's constants and the seeded
//! object-pose sampler.

use std::fmt;
use std::str::FromStr;

use anyhow::{bail, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Control period in seconds (50 Hz).
pub const CONTROL_DT: f64 = 0.02;

/// Physics steps per control step (the scenes keep MuJoCo's 0.002 s timestep).
pub const PHYSICS_SUBSTEPS: usize = 10;

/// Control steps of an episode, as in ACT.
pub const EPISODE_LEN: usize = 400;

/// Control steps of an insertion human(-proxy) episode, as in ACT.
pub const INSERTION_HUMAN_EPISODE_LEN: usize = 500;

/// Length of the action and of the qpos/qvel observations: per arm 6 joints
/// and one normalised gripper value (left arm first).
pub const ACTION_DIM: usize = 14;

/// Finger position of a fully open gripper (m), used to normalise.
pub const GRIPPER_OPEN: f64 = 0.058;

/// Finger position of a fully closed gripper (m), used to normalise.
pub const GRIPPER_CLOSE: f64 = 0.01844;

/// ACT's start pose of the 16 arm joints (per arm: 6 joints, then the left
/// and right finger slides).
pub const START_ARM_POSE: [f64; 16] = [
    0.0, -0.96, 1.16, 0.0, -0.3, 0.0, 0.02239, -0.02239, //
    0.0, -0.96, 1.16, 0.0, -0.3, 0.0, 0.02239, -0.02239,
];

/// Height at which objects are placed on reset (m).
pub const OBJECT_Z: f64 = 0.05;

/// Normalised gripper value in [0, 1] to a finger position target (m).
pub fn gripper_unnormalize(g: f64) -> f64 {
    g * (GRIPPER_OPEN - GRIPPER_CLOSE) + GRIPPER_CLOSE
}

/// Finger position (m) to the normalised gripper value.
pub fn gripper_normalize(x: f64) -> f64 {
    (x - GRIPPER_CLOSE) / (GRIPPER_OPEN - GRIPPER_CLOSE)
}

/// Finger velocity (m/s) to the normalised gripper velocity.
pub fn gripper_velocity_normalize(v: f64) -> f64 {
    v / (GRIPPER_OPEN - GRIPPER_CLOSE)
}

/// One of the two bimanual tasks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Task {
    /// The right arm picks the red cube and hands it to the left arm.
    TransferCube,
    /// The arms lift the peg and the socket and insert the peg.
    Insertion,
}

impl Task {
    /// Both tasks, in a fixed order.
    pub const ALL: [Task; 2] = [Task::TransferCube, Task::Insertion];

    /// ACT's name of the task (`sim_transfer_cube`, `sim_insertion`).
    pub fn name(self) -> &'static str {
        match self {
            Task::TransferCube => "sim_transfer_cube",
            Task::Insertion => "sim_insertion",
        }
    }

    /// The joint-space scene file.
    pub fn joint_scene(self) -> &'static str {
        match self {
            Task::TransferCube => super::TRANSFER_CUBE_XML,
            Task::Insertion => super::INSERTION_XML,
        }
    }

    /// The end-effector (mocap) scene file.
    pub fn ee_scene(self) -> &'static str {
        match self {
            Task::TransferCube => "bimanual_viperx_end_effector_transfer_cube.xml",
            Task::Insertion => "bimanual_viperx_end_effector_insertion.xml",
        }
    }

    /// Length of the free-object part of qpos: 7 per object.
    pub fn object_qpos_len(self) -> usize {
        match self {
            Task::TransferCube => 7,
            Task::Insertion => 14,
        }
    }

    /// Samples the object poses of an episode from `seed`: position and
    /// identity quaternion (w first) per object, in qpos order.
    ///
    /// - transfer: cube x ~ U[0, 0.2], y ~ U[0.4, 0.6];
    /// - insertion: peg x ~ U[0.1, 0.2], then socket x ~ U[-0.2, -0.1], both
    ///   y ~ U[0.4, 0.6].
    pub fn sample_object_poses(self, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut pose = |x_range: (f64, f64)| {
            let x = rng.gen_range(x_range.0..=x_range.1);
            let y = rng.gen_range(0.4..=0.6);
            [x, y, OBJECT_Z, 1.0, 0.0, 0.0, 0.0]
        };
        match self {
            Task::TransferCube => pose(CUBE_X_RANGE).to_vec(),
            Task::Insertion => {
                let peg = pose(PEG_X_RANGE);
                let socket = pose(SOCKET_X_RANGE);
                peg.iter().chain(&socket).copied().collect()
            }
        }
    }
}

/// Range of the cube's x on reset.
pub const CUBE_X_RANGE: (f64, f64) = (0.0, 0.2);
/// Range of the peg's x on reset.
pub const PEG_X_RANGE: (f64, f64) = (0.1, 0.2);
/// Range of the socket's x on reset.
pub const SOCKET_X_RANGE: (f64, f64) = (-0.2, -0.1);
/// Range of every object's y on reset.
pub const OBJECT_Y_RANGE: (f64, f64) = (0.4, 0.6);

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Where the demonstrations of a task id come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum DemoSource {
    /// ACT's waypoint policy, replayed in joint space.
    Scripted,
    /// The human-proxy generator (scripted waypoints with human-like noise);
    /// not real teleoperation.
    HumanProxy,
}

impl DemoSource {
    /// The value stored in dataset metadata (`scripted`, `human-proxy`).
    pub fn label(self) -> &'static str {
        match self {
            DemoSource::Scripted => "scripted",
            DemoSource::HumanProxy => "human-proxy",
        }
    }
}

/// A task id such as `sim_transfer_cube_scripted` or `sim_insertion_human`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TaskId {
    /// The task.
    pub task: Task,
    /// Where its demonstrations come from.
    pub source: DemoSource,
}

impl TaskId {
    /// All four task ids.
    pub const ALL: [TaskId; 4] = [
        TaskId { task: Task::TransferCube, source: DemoSource::Scripted },
        TaskId { task: Task::Insertion, source: DemoSource::Scripted },
        TaskId { task: Task::TransferCube, source: DemoSource::HumanProxy },
        TaskId { task: Task::Insertion, source: DemoSource::HumanProxy },
    ];

    /// Control steps of an episode: 400, or 500 for insertion human.
    pub fn episode_len(self) -> usize {
        match (self.task, self.source) {
            (Task::Insertion, DemoSource::HumanProxy) => INSERTION_HUMAN_EPISODE_LEN,
            _ => EPISODE_LEN,
        }
    }
}

impl fmt::Display for TaskId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let suffix = match self.source {
            DemoSource::Scripted => "scripted",
            DemoSource::HumanProxy => "human",
        };
        write!(f, "{}_{suffix}", self.task.name())
    }
}

impl FromStr for TaskId {
    type Err = anyhow::Error;

    fn from_str(s: &str) -> Result<Self> {
        match TaskId::ALL.iter().find(|id| id.to_string() == s) {
            Some(id) => Ok(*id),
            None => {
                let known: Vec<String> = TaskId::ALL.iter().map(ToString::to_string).collect();
                bail!("unknown task id {s:?}; expected one of {}", known.join(", "))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_ids_round_trip_and_reject_unknown() {
        for id in TaskId::ALL {
            assert_eq!(id.to_string().parse::<TaskId>().unwrap(), id);
        }
        let err = "sim_fold_towel".parse::<TaskId>().unwrap_err().to_string();
        assert!(err.contains("sim_fold_towel") && err.contains("sim_insertion_human"), "{err}");
        assert_eq!("sim_insertion_human".parse::<TaskId>().unwrap().episode_len(), 500);
        assert_eq!("sim_insertion_scripted".parse::<TaskId>().unwrap().episode_len(), 400);
    }

    #[test]
    fn gripper_mapping_matches_act() {
        assert_eq!(gripper_unnormalize(0.0), GRIPPER_CLOSE);
        assert!((gripper_unnormalize(1.0) - GRIPPER_OPEN).abs() < 1e-15);
        assert!((gripper_normalize(gripper_unnormalize(0.37)) - 0.37).abs() < 1e-12);
    }
}
