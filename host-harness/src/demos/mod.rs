//! Demonstrations as ACT makes them: run a waypoint plan in the end-effector
//! scene, record the joint trajectory, put the commanded gripper values in
//! its gripper entries, and replay it in the joint-space scene. The replay
//! (observations, actions, rewards, optional `top` images) is the
//! demonstration; only successful ones become training data.
//!
//! One step beyond ACT: the joint scene's arm joints settle a few
//! milliradians short of their position targets, enough to leave the peg
//! short of the pin, so the replay is repeated with the measured tracking
//! error added to the arm targets (iterative learning control, see
//! [`DemoOptions::tracking_iterations`]). Measured over seeds 0..100:
//! scripted insertion 32/28% (success / held 10 steps) with the raw replay,
//! 97/97% with 2 iterations; transfer stays at 100/100%.
//!
//! - [`scripted`]: ACT's waypoint policies.
//! - [`human`]: the human-proxy generator (timing jitter, smooth end-effector
//!   perturbations, hesitations, missed grasps with a re-grasp). It is not
//!   human teleoperation.

pub mod evaluate;
pub mod human;
pub mod plan;
pub mod record;
pub mod scripted;

use anyhow::{ensure, Result};

use crate::sim::ee::{EeEnv, DEFAULT_WELD_TORQUESCALE};
use crate::sim::env::{AlohaEnv, EnvConfig, RenderSettings};
use crate::sim::reward::SuccessTracker;
use crate::sim::task::{gripper_normalize, DemoSource, TaskId, ACTION_DIM};
use plan::BimanualPlan;

/// Default of [`DemoOptions::tracking_iterations`]. Measured on scripted
/// insertion (30 seeds, success / held): 30/27% with 0, 93/93% with 1,
/// 97/97% with 2.
pub const DEFAULT_TRACKING_ITERATIONS: usize = 2;

/// Indices of the 12 arm joints in the 14-D layout (not the grippers).
const ARM_JOINTS: [usize; 12] = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12];

/// Settings of a [`DemoGenerator`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DemoOptions {
    /// Torquescale of both welds of the end-effector scene.
    pub weld_torquescale: f64,
    /// Render `top` at every step of the replay with these settings (`None`:
    /// physics only, no images).
    pub render: Option<RenderSettings>,
    /// Parameters of the human-proxy generator (used for `*_human` ids).
    pub human: human::HumanProxyParams,
    /// Iterations of tracking-error compensation of the joint-space replay
    /// (see [`DemoGenerator::from_plan`]); 0 replays ACT's raw joint
    /// trajectory.
    pub tracking_iterations: usize,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            weld_torquescale: DEFAULT_WELD_TORQUESCALE,
            render: None,
            human: human::HumanProxyParams::default(),
            tracking_iterations: DEFAULT_TRACKING_ITERATIONS,
        }
    }
}

/// One demonstration episode of `T` control steps: `qpos[t]`, `qvel[t]` and
/// `images` frame `t` are observed before `action[t]` is applied.
#[derive(Clone, Debug, PartialEq)]
pub struct Demonstration {
    /// The task id it was made for.
    pub task_id: TaskId,
    /// The seed of the object poses (and of the human-proxy noise).
    pub seed: u64,
    /// Object qpos at reset (7 per object).
    pub objects: Vec<f64>,
    /// Joint observations, `T` rows.
    pub qpos: Vec<[f64; ACTION_DIM]>,
    /// Joint velocity observations, `T` rows.
    pub qvel: Vec<[f64; ACTION_DIM]>,
    /// Joint-space actions, `T` rows.
    pub action: Vec<[f64; ACTION_DIM]>,
    /// Reward after each action, `T` entries.
    pub rewards: Vec<u8>,
    /// Render settings of `images`, when rendered.
    pub render: Option<RenderSettings>,
    /// `T * H * W * 3` RGB bytes of `top` (empty when not rendered).
    pub images: Vec<u8>,
    /// Success bookkeeping of the replay.
    pub tracker: SuccessTracker,
    /// Maximum reward of the end-effector rollout the actions came from
    /// (`None` for a plain replay).
    pub ee_max_reward: Option<u8>,
    /// Largest arm-joint tracking error (rad) of this replay against the
    /// end-effector rollout's joint trajectory: `max |ee_qpos[t] -
    /// replay_qpos[t + 1]|` over steps and the 12 arm joints (`None` for a
    /// plain replay).
    pub tracking_error: Option<f64>,
}

impl Demonstration {
    /// Number of control steps.
    pub fn len(&self) -> usize {
        self.action.len()
    }

    /// Whether there are no steps.
    pub fn is_empty(&self) -> bool {
        self.action.is_empty()
    }

    /// The replay's maximum reward reached 4.
    pub fn success(&self) -> bool {
        self.tracker.success()
    }

    /// Reward 4 held for 10 consecutive steps.
    pub fn held_success(&self) -> bool {
        self.tracker.held_success()
    }
}

/// Makes demonstrations of one task id, reusing its two loaded scenes.
#[derive(Debug)]
pub struct DemoGenerator {
    task_id: TaskId,
    options: DemoOptions,
    ee: EeEnv,
    joint: AlohaEnv,
}

impl DemoGenerator {
    /// Loads both scenes of `task_id`'s task.
    ///
    /// # Errors
    /// Fails when a scene cannot be loaded or an option is invalid.
    pub fn new(task_id: TaskId, options: DemoOptions) -> Result<Self> {
        options.human.validate()?;
        let ee = EeEnv::new(task_id.task, options.weld_torquescale)?;
        let config = EnvConfig {
            episode_len: task_id.episode_len(),
            render: options.render.unwrap_or_default(),
            ..EnvConfig::default()
        };
        let joint = AlohaEnv::new(task_id.task, config)?;
        Ok(Self { task_id, options, ee, joint })
    }

    /// The task id.
    pub fn task_id(&self) -> TaskId {
        self.task_id
    }

    /// The options.
    pub fn options(&self) -> &DemoOptions {
        &self.options
    }

    /// One demonstration from `seed` (scripted or human-proxy by the task
    /// id). Returns it whether or not it succeeded.
    ///
    /// # Errors
    /// Fails when a simulation or render call fails.
    pub fn generate(&mut self, seed: u64) -> Result<Demonstration> {
        let task = self.task_id.task;
        let len = self.task_id.episode_len();
        let objects = task.sample_object_poses(seed);
        self.ee.reset_with_objects(&objects)?;
        let (left, right) = self.ee.mocap_poses();
        let plan = scripted::scripted_plan(task, left, right, &objects);
        let (plan, offsets) = match self.task_id.source {
            DemoSource::Scripted => (plan, vec![[[0.0; 3]; 2]; len]),
            DemoSource::HumanProxy => human::humanize(task, &plan, len, seed, &self.options.human),
        };
        self.from_plan(seed, &objects, &plan, &offsets)
    }

    /// Runs `plan` (plus per-step position `offsets[t] = [left, right]`) in
    /// the end-effector scene from `objects`, then replays its joint
    /// trajectory. Tests use it to run modified plans.
    ///
    /// # Errors
    /// Fails when `offsets` is shorter than the episode or a call fails.
    pub fn from_plan(
        &mut self,
        seed: u64,
        objects: &[f64],
        plan: &BimanualPlan,
        offsets: &[[[f64; 3]; 2]],
    ) -> Result<Demonstration> {
        let len = self.task_id.episode_len();
        ensure!(offsets.len() >= len, "need {len} offsets, got {}", offsets.len());
        self.ee.reset_with_objects(objects)?;
        let mut actions = Vec::with_capacity(len);
        let mut ee_max_reward = 0;
        for (t, offset) in offsets.iter().enumerate().take(len) {
            // Joint trajectory entry t: the state reached, with the gripper
            // entries set to the gripper commands in force (ACT's recipe).
            let mut joint = self.ee.observation().qpos;
            let ctrl = self.ee.gripper_ctrl();
            joint[6] = gripper_normalize(ctrl[0]);
            joint[13] = gripper_normalize(ctrl[2]);
            actions.push(joint);
            let mut a = plan.action(t as f64);
            for k in 0..3 {
                a.left.pos[k] += offset[0][k];
                a.right.pos[k] += offset[1][k];
            }
            self.ee.step(&a);
            ee_max_reward = ee_max_reward.max(self.ee.reward());
        }
        let mut demo = self.compensated_replay(seed, objects, &actions)?;
        demo.ee_max_reward = Some(ee_max_reward);
        Ok(demo)
    }

    /// Replays `reference` (ACT's joint trajectory) with iterative learning
    /// control of the arm joints' tracking error.
    ///
    /// The joint scene's position actuators settle a few milliradians short
    /// of their targets (the arm joints' frictionloss against the actuator
    /// gains), which leaves the peg about a millimetre short of the pin. So
    /// after each replay, the error `reference[t] - qpos[t + 1]` between the
    /// joint target of step `t` and the state the replay reached after it is
    /// added to that step's arm targets, and the trajectory is replayed
    /// again, [`DemoOptions::tracking_iterations`] times. Gripper entries
    /// keep the commanded gripper values. The last replay, with the actions
    /// it actually commanded, is the demonstration.
    fn compensated_replay(
        &mut self,
        seed: u64,
        objects: &[f64],
        reference: &[[f64; ACTION_DIM]],
    ) -> Result<Demonstration> {
        let mut actions = reference.to_vec();
        let mut iteration = 0;
        loop {
            let mut demo = self.replay(seed, objects, &actions)?;
            let final_qpos = self.joint.observation().qpos;
            let reached = |t: usize| if t + 1 < demo.qpos.len() { demo.qpos[t + 1] } else { final_qpos };
            let mut worst = 0.0f64;
            let errors: Vec<[f64; ACTION_DIM]> = (0..actions.len())
                .map(|t| {
                    let q = reached(t);
                    let mut e = [0.0; ACTION_DIM];
                    for &j in &ARM_JOINTS {
                        e[j] = reference[t][j] - q[j];
                        worst = worst.max(e[j].abs());
                    }
                    e
                })
                .collect();
            demo.tracking_error = Some(worst);
            if iteration == self.options.tracking_iterations {
                return Ok(demo);
            }
            for (a, e) in actions.iter_mut().zip(&errors) {
                for &j in &ARM_JOINTS {
                    a[j] += e[j];
                }
            }
            iteration += 1;
        }
    }

    /// Replays joint-space `actions` from `objects`, recording observations,
    /// rewards and (when configured) images.
    ///
    /// # Errors
    /// Fails when an action is invalid or rendering fails.
    pub fn replay(&mut self, seed: u64, objects: &[f64], actions: &[[f64; ACTION_DIM]]) -> Result<Demonstration> {
        let render = self.options.render;
        let mut obs = self.joint.reset_with_objects(objects)?;
        let mut demo = Demonstration {
            task_id: self.task_id,
            seed,
            objects: objects.to_vec(),
            qpos: Vec::with_capacity(actions.len()),
            qvel: Vec::with_capacity(actions.len()),
            action: actions.to_vec(),
            rewards: Vec::with_capacity(actions.len()),
            render,
            images: Vec::new(),
            tracker: SuccessTracker::default(),
            ee_max_reward: None,
            tracking_error: None,
        };
        for action in actions {
            demo.qpos.push(obs.qpos);
            demo.qvel.push(obs.qvel);
            if render.is_some() {
                demo.images.extend_from_slice(self.joint.render_top()?);
            }
            let out = self.joint.step(action)?;
            demo.rewards.push(out.reward);
            obs = out.observation;
        }
        demo.tracker = *self.joint.tracker();
        Ok(demo)
    }
}
