//! The joint-space ALOHA environment of ACT: 14-D joint/gripper actions at
//! 50 Hz, 14-D qpos/qvel observations, seeded resets, stage rewards, and the
//! `top` camera rendered only when asked for.
//!
//! ```no_run
//! use host_harness::sim::env::{AlohaEnv, EnvConfig};
//! use host_harness::sim::task::Task;
//! let mut env = AlohaEnv::new(Task::TransferCube, EnvConfig::default())?;
//! let obs = env.reset(7)?;
//! let mut action = obs.qpos; // hold the start pose
//! action[6] = 1.0; // open the left gripper
//! let outcome = env.step(&action)?;
//! let frame = env.render_top()?; // height * width * 3 RGB bytes, row major
//! # let _ = (outcome, frame);
//! # Ok::<(), anyhow::Error>(())
//! ```

use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};

use super::reward::{ContactProbe, SuccessTracker};
use super::task::{
    gripper_normalize, gripper_unnormalize, gripper_velocity_normalize, Task, ACTION_DIM, EPISODE_LEN,
    PHYSICS_SUBSTEPS, START_ARM_POSE,
};
use super::{CameraRenderer, RenderOptions, Scene, TOP_CAMERA};

/// How the `top` camera is rendered. Stored in dataset metadata: training and
/// evaluation must use the same settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RenderSettings {
    /// Image height in pixels.
    pub height: usize,
    /// Image width in pixels.
    pub width: usize,
    /// Draw the shadows the scene asks for (a 4096 shadow map; slow on CPU).
    pub shadows: bool,
    /// MSAA samples per pixel (0: off; the scene ships with 4).
    pub msaa_samples: u32,
}

impl Default for RenderSettings {
    /// ACT's 480x640, without shadows or MSAA (several times faster than
    /// the scene as shipped on a software renderer).
    fn default() -> Self {
        Self { height: 480, width: 640, shadows: false, msaa_samples: 0 }
    }
}

impl RenderSettings {
    /// The settings at `height` x `width`, without shadows or MSAA.
    pub fn plain(height: usize, width: usize) -> Self {
        Self { height, width, shadows: false, msaa_samples: 0 }
    }

    /// The scene as it ships: shadows and 4x MSAA, as gym-aloha renders it.
    pub fn as_shipped(height: usize, width: usize) -> Self {
        Self { height, width, shadows: true, msaa_samples: 4 }
    }

    /// The renderer options part of the settings.
    pub fn options(&self) -> RenderOptions {
        RenderOptions { shadows: self.shadows, msaa_samples: self.msaa_samples }
    }
}

/// When an episode ends before its last step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum EarlyTermination {
    /// Always run the full episode (ACT's behaviour).
    #[default]
    Never,
    /// End as soon as the reward first reaches 4 (success as ACT counts it).
    OnSuccess,
    /// End once reward 4 has held for [`super::reward::HELD_STEPS`] steps.
    OnHeldSuccess,
}

/// Settings of an [`AlohaEnv`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EnvConfig {
    /// Control steps per episode ([`EPISODE_LEN`] = 400; 500 for insertion human).
    pub episode_len: usize,
    /// Optional early end on success.
    pub early_termination: EarlyTermination,
    /// How [`AlohaEnv::render_top`] renders.
    pub render: RenderSettings,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self { episode_len: EPISODE_LEN, early_termination: EarlyTermination::Never, render: RenderSettings::default() }
    }
}

/// The proprioceptive observation, in the action's layout: per arm (left
/// first) 6 joints and the normalised gripper.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// Joint positions (rad) and normalised gripper positions.
    pub qpos: [f64; ACTION_DIM],
    /// Joint velocities (rad/s) and normalised gripper velocities.
    pub qvel: [f64; ACTION_DIM],
}

/// What [`AlohaEnv::step`] returns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    /// The observation after the step.
    pub observation: Observation,
    /// Stage reward 0..4 of the state reached.
    pub reward: u8,
    /// The episode's maximum reward so far is 4.
    pub success: bool,
    /// Reward 4 has held for 10 consecutive steps at some point.
    pub held_success: bool,
    /// The episode is over (last step, or early termination); further steps
    /// fail until the next reset.
    pub done: bool,
}

/// Index of the 14-D layout's entries in the model's 16 arm qpos entries:
/// the gripper entry reads the left finger slide of each arm.
const ARM_QPOS_INDEX: [usize; ACTION_DIM] = [0, 1, 2, 3, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14];

/// Reads the 14-D qpos/qvel observation from the model's 16 arm entries.
pub(crate) fn arm_observation(qpos: &[f64], qvel: &[f64]) -> Observation {
    let mut obs = Observation { qpos: [0.0; ACTION_DIM], qvel: [0.0; ACTION_DIM] };
    for (i, &src) in ARM_QPOS_INDEX.iter().enumerate() {
        let gripper = i == 6 || i == 13;
        obs.qpos[i] = if gripper { gripper_normalize(qpos[src]) } else { qpos[src] };
        obs.qvel[i] = if gripper { gripper_velocity_normalize(qvel[src]) } else { qvel[src] };
    }
    obs
}

/// Checks an action's length and values.
fn check_action(action: &[f64]) -> Result<()> {
    ensure!(action.len() == ACTION_DIM, "an action has {ACTION_DIM} entries, got {}", action.len());
    if let Some(i) = action.iter().position(|v| !v.is_finite()) {
        bail!("action entry {i} is {} (not finite)", action[i]);
    }
    Ok(())
}

/// One moment of an episode, from [`AlohaEnv::snapshot`].
pub struct EnvSnapshot {
    data: mujoco_rs::prelude::MjData<Box<mujoco_rs::prelude::MjModel>>,
    tracker: SuccessTracker,
    steps: usize,
    last_reward: u8,
    done: bool,
}

/// The joint-space simulation of one task.
#[derive(Debug)]
pub struct AlohaEnv {
    task: Task,
    config: EnvConfig,
    scene: Scene,
    probe: ContactProbe,
    renderer: Option<CameraRenderer>,
    tracker: SuccessTracker,
    steps: usize,
    last_reward: u8,
    done: bool,
}

impl AlohaEnv {
    /// Loads `task`'s joint-space scene. The environment needs a
    /// [`AlohaEnv::reset`] before its first step.
    ///
    /// # Errors
    /// Fails when the scene is missing or lacks a geom the reward reads, or
    /// when `config` has a zero episode length or image size.
    pub fn new(task: Task, config: EnvConfig) -> Result<Self> {
        ensure!(config.episode_len > 0, "the episode length must be positive");
        let (h, w) = (config.render.height, config.render.width);
        ensure!(h > 0 && w > 0, "cannot render a {h}x{w} image");
        ensure!(
            h <= super::MAX_RENDER_SIDE && w <= super::MAX_RENDER_SIDE,
            "cannot render a {h}x{w} image: each side must be at most {} pixels",
            super::MAX_RENDER_SIDE
        );
        let path = super::scene_path(task.joint_scene())?;
        let model = mujoco_rs::prelude::MjModel::from_xml(&path)
            .with_context(|| format!("MuJoCo could not load {}", path.display()))?;
        let probe = ContactProbe::new(task, &model)?;
        let nq = model.ffi().nq as usize;
        ensure!(
            nq == 16 + task.object_qpos_len(),
            "{}: expected {} qpos entries, found {nq}",
            path.display(),
            16 + task.object_qpos_len()
        );
        let scene = Scene::from_model(model, &path);
        Ok(Self {
            task,
            config,
            scene,
            probe,
            renderer: None,
            tracker: SuccessTracker::default(),
            steps: 0,
            last_reward: 0,
            done: true,
        })
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// The settings.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// The underlying scene (model and state).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Starts an episode with the object poses drawn from `seed` (see
    /// [`Task::sample_object_poses`]) and the arms at ACT's start pose.
    ///
    /// # Errors
    /// See [`AlohaEnv::reset_with_objects`].
    pub fn reset(&mut self, seed: u64) -> Result<Observation> {
        let objects = self.task.sample_object_poses(seed);
        self.reset_with_objects(&objects)
    }

    /// Starts an episode with the given object qpos (7 per object: position,
    /// quaternion w first), the arms and their position targets at
    /// [`START_ARM_POSE`], and zero velocities.
    ///
    /// # Errors
    /// Fails when `objects` has the wrong length or a non-finite value.
    pub fn reset_with_objects(&mut self, objects: &[f64]) -> Result<Observation> {
        let want = self.task.object_qpos_len();
        ensure!(objects.len() == want, "{} has {want} object qpos entries, got {}", self.task, objects.len());
        ensure!(objects.iter().all(|v| v.is_finite()), "object poses must be finite: {objects:?}");
        let data = self.scene.data_mut();
        data.reset();
        data.qpos_mut()[..16].copy_from_slice(&START_ARM_POSE);
        data.qpos_mut()[16..].copy_from_slice(objects);
        data.ctrl_mut().copy_from_slice(&START_ARM_POSE);
        data.forward();
        self.tracker = SuccessTracker::default();
        self.steps = 0;
        self.last_reward = self.probe.reward(self.scene.data());
        self.done = false;
        Ok(self.observation())
    }

    /// Applies `action` for one control step (10 physics steps).
    ///
    /// Per arm, the 6 joint targets go to the position actuators and the
    /// gripper value g to the two fingers as `[x, -x]`, `x = g (0.058 -
    /// 0.01844) + 0.01844`. Targets outside an actuator's range are clipped
    /// by MuJoCo, as in ACT.
    ///
    /// # Errors
    /// Fails on a wrong length, a non-finite entry, or when the episode is
    /// over or was never reset.
    pub fn step(&mut self, action: &[f64]) -> Result<StepOutcome> {
        check_action(action)?;
        ensure!(!self.done, "the episode is over (or was never started); call reset first");
        {
            let ctrl = self.scene.data_mut().ctrl_mut();
            // Per arm: 7 action entries drive 8 actuators (6 joints, 2 fingers).
            for (a, c) in action.chunks_exact(7).zip(ctrl.chunks_exact_mut(8)) {
                c[..6].copy_from_slice(&a[..6]);
                let x = gripper_unnormalize(a[6]);
                c[6] = x;
                c[7] = -x;
            }
        }
        self.scene.step_control(PHYSICS_SUBSTEPS);
        self.steps += 1;
        let reward = self.probe.reward(self.scene.data());
        self.last_reward = reward;
        self.tracker.record(reward);
        self.done = self.steps >= self.config.episode_len
            || match self.config.early_termination {
                EarlyTermination::Never => false,
                EarlyTermination::OnSuccess => self.tracker.success(),
                EarlyTermination::OnHeldSuccess => self.tracker.held_success(),
            };
        Ok(StepOutcome {
            observation: self.observation(),
            reward,
            success: self.tracker.success(),
            held_success: self.tracker.held_success(),
            done: self.done,
        })
    }

    /// The current 14-D qpos/qvel observation.
    pub fn observation(&self) -> Observation {
        let data = self.scene.data();
        arm_observation(data.qpos(), data.qvel())
    }

    /// The full model qpos (16 arm entries, then 7 per object).
    pub fn full_qpos(&self) -> &[f64] {
        self.scene.data().qpos()
    }

    /// The current object qpos (7 per object: position, quaternion w first).
    pub fn object_poses(&self) -> &[f64] {
        &self.scene.data().qpos()[16..]
    }

    /// Reward of the current state.
    pub fn reward(&self) -> u8 {
        self.last_reward
    }

    /// The episode's reward bookkeeping (maximum, held runs).
    pub fn tracker(&self) -> &SuccessTracker {
        &self.tracker
    }

    /// Control steps taken this episode.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Whether the episode is over.
    pub fn done(&self) -> bool {
        self.done
    }

    /// The whole state of the episode: MuJoCo's data (state, derived
    /// quantities and solver warm start, so the next step computes the same
    /// bits), the reward bookkeeping and the step count. With
    /// [`AlohaEnv::restore`] it lets an evaluation-only policy try several
    /// futures from one state (the rollout oracle).
    pub fn snapshot(&self) -> EnvSnapshot {
        EnvSnapshot {
            data: self.scene.data().clone(),
            tracker: self.tracker,
            steps: self.steps,
            last_reward: self.last_reward,
            done: self.done,
        }
    }

    /// [`AlohaEnv::snapshot`] into an existing snapshot of this
    /// environment, reusing its memory (the model is not copied again).
    ///
    /// # Errors
    /// `into` was taken from another task's environment.
    pub fn snapshot_into(&self, into: &mut EnvSnapshot) -> Result<()> {
        self.scene
            .data()
            .copy_to(&mut into.data)
            .map_err(|e| anyhow::anyhow!("the snapshot belongs to another scene: {e}"))?;
        into.tracker = self.tracker;
        into.steps = self.steps;
        into.last_reward = self.last_reward;
        into.done = self.done;
        Ok(())
    }

    /// Returns to the state `snapshot` holds.
    ///
    /// # Errors
    /// The snapshot was taken from another task's environment.
    pub fn restore(&mut self, snapshot: &EnvSnapshot) -> Result<()> {
        snapshot
            .data
            .copy_to(self.scene.data_mut())
            .map_err(|e| anyhow::anyhow!("the snapshot belongs to another scene: {e}"))?;
        self.tracker = snapshot.tracker;
        self.steps = snapshot.steps;
        self.last_reward = snapshot.last_reward;
        self.done = snapshot.done;
        Ok(())
    }

    /// Renders the `top` camera of the current state with the configured
    /// [`RenderSettings`] and returns `height * width * 3` RGB bytes, row
    /// major, top row first (an `(H, W, 3)` uint8 image). The GL context is
    /// opened on the first call; nothing is rendered unless this is called.
    ///
    /// # Errors
    /// Fails when no offscreen GL context can be opened or rendering fails.
    pub fn render_top(&mut self) -> Result<&[u8]> {
        if self.renderer.is_none() {
            let r = self.config.render;
            self.renderer = Some(CameraRenderer::new(&mut self.scene, TOP_CAMERA, r.height, r.width, r.options())?);
        }
        let renderer = self.renderer.as_mut().expect("renderer created above");
        renderer.render(&mut self.scene)
    }
}
