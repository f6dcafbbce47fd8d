//! ACT's end-effector scenes: each gripper is welded to a mocap body, so a
//! policy moves the mocap poses and the arms follow. Used only to generate
//! scripted demonstrations, whose joint trajectory is then replayed in the
//! joint-space [`super::env::AlohaEnv`].

use anyhow::{ensure, Context, Result};
use mujoco_rs::prelude::*;

use super::env::{arm_observation, Observation};
use super::reward::ContactProbe;
use super::task::{gripper_unnormalize, Task, GRIPPER_CLOSE, PHYSICS_SUBSTEPS, START_ARM_POSE};
use super::Scene;

/// Index of a weld's torquescale in MuJoCo 3's `eq_data` row (anchor 3,
/// relative pose 7, then torquescale).
pub const WELD_TORQUESCALE_INDEX: usize = 10;

/// Torquescale that the demonstrations use for both welds, chosen by
/// measurement (`host-harness scripted-eval --torquescale`, 100 seeds,
/// success / held 10 steps): transfer 23/0% at the file's 1, 55/46% at 2,
/// 100/96% at 3, 100/100% at 5..20; insertion 0/0% at 1, 28/26% at 2, 29/11%
/// at 3, 8/8% at 5, 32/28% at 10. At 1 MuJoCo 3's welds let the pitched
/// gripper rotate and the cube slips out; 10 is best for both tasks. (The
/// insertion rates were measured on ACT's raw joint replay; with the
/// replay's tracking compensation, `crate::demos::DemoOptions`, insertion
/// at 10 reaches 97/97%, its end-effector rollouts 93%.)
pub const DEFAULT_WELD_TORQUESCALE: f64 = 10.0;

/// ACT's start pose of the left mocap body (tracks the gripper's fingertips).
pub const LEFT_MOCAP_START: [f64; 3] = [-0.31718881 + 0.1, 0.5, 0.29525084];
/// ACT's start pose of the right mocap body.
pub const RIGHT_MOCAP_START: [f64; 3] = [0.31718881 - 0.1, 0.49999888, 0.29525084];

/// A pose: position (m) and unit quaternion (w first).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Position in the world frame.
    pub pos: [f64; 3],
    /// Orientation, w first.
    pub quat: [f64; 4],
}

/// One end-effector control: both mocap poses and both normalised grippers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EeAction {
    /// Left mocap target.
    pub left: Pose,
    /// Right mocap target.
    pub right: Pose,
    /// Left gripper in [0, 1] (0 closed, 1 open).
    pub left_gripper: f64,
    /// Right gripper in [0, 1].
    pub right_gripper: f64,
}

/// The end-effector simulation of one task.
#[derive(Debug)]
pub struct EeEnv {
    task: Task,
    scene: Scene,
    probe: ContactProbe,
    left_mocap: usize,
    right_mocap: usize,
}

/// Index into `mocap_pos` of mocap body `name`.
fn mocap_index(model: &MjModel, name: &str) -> Result<usize> {
    let body = model.name_to_id(MjtObjBase::mjOBJ_BODY, name).with_context(|| format!("no body named {name:?}"))?;
    let id = model.body_mocapid()[body];
    ensure!(id >= 0, "body {name:?} is not a mocap body");
    Ok(id as usize)
}

impl EeEnv {
    /// Loads `task`'s end-effector scene with both welds' torquescale set to
    /// `weld_torquescale`.
    ///
    /// # Errors
    /// Fails when the scene is missing, has no two welds, or the torquescale
    /// is not positive and finite.
    pub fn new(task: Task, weld_torquescale: f64) -> Result<Self> {
        ensure!(
            weld_torquescale.is_finite() && weld_torquescale > 0.0,
            "weld torquescale must be positive, got {weld_torquescale}"
        );
        let path = super::scene_path(task.ee_scene())?;
        let mut model =
            MjModel::from_xml(&path).with_context(|| format!("MuJoCo could not load {}", path.display()))?;
        ensure!(model.ffi().neq == 2, "{}: expected 2 weld constraints, found {}", path.display(), model.ffi().neq);
        // SAFETY: only numbers in the existing eq_data rows change.
        for row in unsafe { model.eq_data_mut() } {
            row[WELD_TORQUESCALE_INDEX] = weld_torquescale;
        }
        let probe = ContactProbe::new(task, &model)?;
        let left_mocap = mocap_index(&model, "mocap_left")?;
        let right_mocap = mocap_index(&model, "mocap_right")?;
        let scene = Scene::from_model(model, &path);
        Ok(Self { task, scene, probe, left_mocap, right_mocap })
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// The underlying scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Resets as ACT does: arms at [`START_ARM_POSE`], mocap bodies at
    /// [`LEFT_MOCAP_START`] / [`RIGHT_MOCAP_START`] with identity
    /// orientation, grippers commanded closed, objects at `objects`.
    ///
    /// # Errors
    /// Fails when `objects` has the wrong length.
    pub fn reset_with_objects(&mut self, objects: &[f64]) -> Result<()> {
        let want = self.task.object_qpos_len();
        ensure!(objects.len() == want, "{} has {want} object qpos entries, got {}", self.task, objects.len());
        let (l, r) = (self.left_mocap, self.right_mocap);
        let data = self.scene.data_mut();
        data.reset();
        data.qpos_mut()[..16].copy_from_slice(&START_ARM_POSE);
        data.qpos_mut()[16..].copy_from_slice(objects);
        data.mocap_pos_mut()[l] = LEFT_MOCAP_START;
        data.mocap_pos_mut()[r] = RIGHT_MOCAP_START;
        data.mocap_quat_mut()[l] = [1.0, 0.0, 0.0, 0.0];
        data.mocap_quat_mut()[r] = [1.0, 0.0, 0.0, 0.0];
        data.ctrl_mut().copy_from_slice(&[GRIPPER_CLOSE, -GRIPPER_CLOSE, GRIPPER_CLOSE, -GRIPPER_CLOSE]);
        data.forward();
        Ok(())
    }

    /// Sets the mocap targets and finger targets, then runs one control step.
    pub fn step(&mut self, action: &EeAction) {
        let (l, r) = (self.left_mocap, self.right_mocap);
        let data = self.scene.data_mut();
        data.mocap_pos_mut()[l] = action.left.pos;
        data.mocap_quat_mut()[l] = action.left.quat;
        data.mocap_pos_mut()[r] = action.right.pos;
        data.mocap_quat_mut()[r] = action.right.quat;
        let (xl, xr) = (gripper_unnormalize(action.left_gripper), gripper_unnormalize(action.right_gripper));
        data.ctrl_mut().copy_from_slice(&[xl, -xl, xr, -xr]);
        self.scene.step_control(PHYSICS_SUBSTEPS);
    }

    /// The current mocap poses (left, right).
    pub fn mocap_poses(&self) -> (Pose, Pose) {
        let data = self.scene.data();
        let pose = |i: usize| Pose { pos: data.mocap_pos()[i], quat: data.mocap_quat()[i] };
        (pose(self.left_mocap), pose(self.right_mocap))
    }

    /// The 14-D joint observation (same layout as the joint-space env).
    pub fn observation(&self) -> Observation {
        arm_observation(self.scene.data().qpos(), self.scene.data().qvel())
    }

    /// The commanded finger targets `[left_l, left_r, right_l, right_r]` (m).
    pub fn gripper_ctrl(&self) -> [f64; 4] {
        let c = self.scene.data().ctrl();
        [c[0], c[1], c[2], c[3]]
    }

    /// The object qpos (7 per object).
    pub fn object_poses(&self) -> &[f64] {
        &self.scene.data().qpos()[16..]
    }

    /// Stage reward of the current contacts (for diagnostics only; the
    /// demonstration's success is judged on its joint-space replay).
    pub fn reward(&self) -> u8 {
        self.probe.reward(self.scene.data())
    }

    /// The welds' `eq_data` rows, to check the torquescale in use.
    pub fn weld_data(&self) -> Vec<[f64; 12]> {
        self.scene
            .model()
            .eq_data()
            .iter()
            .map(|r| {
                let mut out = [0.0; 12];
                out.copy_from_slice(&r[..12]);
                out
            })
            .collect()
    }
}
