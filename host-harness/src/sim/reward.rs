//! ACT's contact-based stage rewards (0..4) and the per-episode success
//! tracking (maximum reward, and whether reward 4 held for
//! [`HELD_STEPS`] consecutive control steps).

use anyhow::{Context, Result};
use mujoco_rs::prelude::*;

use super::task::Task;

/// The top stage reward; an episode whose maximum reaches it is a success.
pub const MAX_REWARD: u8 = 4;

/// Consecutive control steps at [`MAX_REWARD`] that count as a held success.
/// A one-step touch can reach reward 4 without a real transfer (a known ACT
/// pitfall), so results report both.
pub const HELD_STEPS: usize = 10;

/// Contacts that the transfer reward reads.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TransferContacts {
    /// The right arm's right finger (`vx300s_right/10_right_gripper_finger`) touches `red_box`.
    pub right_finger_box: bool,
    /// The left arm's left finger (`vx300s_left/10_left_gripper_finger`) touches `red_box`.
    pub left_finger_box: bool,
    /// `red_box` touches the `table`.
    pub box_table: bool,
}

/// Transfer stage reward: 1 right finger on the box; 2 that and the box off
/// the table; 3 left finger on the box; 4 left finger on it and off the table.
pub fn transfer_reward(c: TransferContacts) -> u8 {
    let mut reward = 0;
    if c.right_finger_box {
        reward = 1;
    }
    if c.right_finger_box && !c.box_table {
        reward = 2;
    }
    if c.left_finger_box {
        reward = 3;
    }
    if c.left_finger_box && !c.box_table {
        reward = 4;
    }
    reward
}

/// Contacts that the insertion reward reads.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct InsertionContacts {
    /// The left arm's left finger touches one of the socket walls `socket-1..4`.
    pub left_finger_socket: bool,
    /// The right arm's right finger touches `red_peg`.
    pub right_finger_peg: bool,
    /// `red_peg` touches the `table`.
    pub peg_table: bool,
    /// A socket wall touches the `table`.
    pub socket_table: bool,
    /// `red_peg` touches a socket wall.
    pub peg_socket: bool,
    /// `red_peg` touches the socket's `pin`.
    pub peg_pin: bool,
}

/// Insertion stage reward: 1 left finger on the socket and right finger on
/// the peg; 2 both and neither object on the table; 3 peg touches the socket
/// while both are lifted; 4 peg touches the pin.
pub fn insertion_reward(c: InsertionContacts) -> u8 {
    let lifted = !c.peg_table && !c.socket_table;
    let mut reward = 0;
    if c.left_finger_socket && c.right_finger_peg {
        reward = 1;
    }
    if c.left_finger_socket && c.right_finger_peg && lifted {
        reward = 2;
    }
    if c.peg_socket && lifted {
        reward = 3;
    }
    if c.peg_pin {
        reward = 4;
    }
    reward
}

/// Geom ids of one task's reward, resolved from a compiled model.
#[derive(Clone, Debug)]
pub struct ContactProbe {
    task: Task,
    left_finger: i32,
    right_finger: i32,
    table: i32,
    /// Transfer: `[red_box]`; insertion: `[red_peg]`.
    held_object: i32,
    /// Insertion only: `socket-1..4`.
    socket_walls: Vec<i32>,
    /// Insertion only: `pin`.
    pin: i32,
}

/// Id of geom `name`, or an error naming it.
fn geom_id(model: &MjModel, name: &str) -> Result<i32> {
    model
        .name_to_id(MjtObjBase::mjOBJ_GEOM, name)
        .map(|id| id as i32)
        .with_context(|| format!("the {name:?} geom the reward needs is missing from the model"))
}

impl ContactProbe {
    /// Resolves the geoms of `task`'s reward in `model` (a joint-space or
    /// end-effector scene of that task).
    ///
    /// # Errors
    /// Fails when a geom is missing.
    pub fn new(task: Task, model: &MjModel) -> Result<Self> {
        let left_finger = geom_id(model, "vx300s_left/10_left_gripper_finger")?;
        let right_finger = geom_id(model, "vx300s_right/10_right_gripper_finger")?;
        let table = geom_id(model, "table")?;
        let (held_object, socket_walls, pin) = match task {
            Task::TransferCube => (geom_id(model, "red_box")?, Vec::new(), -1),
            Task::Insertion => {
                let walls = (1..=4).map(|i| geom_id(model, &format!("socket-{i}"))).collect::<Result<_>>()?;
                (geom_id(model, "red_peg")?, walls, geom_id(model, "pin")?)
            }
        };
        Ok(Self { task, left_finger, right_finger, table, held_object, socket_walls, pin })
    }

    /// The stage reward of the current contacts in `data`.
    pub fn reward(&self, data: &MjData<Box<MjModel>>) -> u8 {
        let pairs: Vec<(i32, i32)> = data.contact().iter().map(|c| (c.geom[0], c.geom[1])).collect();
        let touch = |a: i32, b: i32| pairs.iter().any(|&(g1, g2)| (g1 == a && g2 == b) || (g1 == b && g2 == a));
        let touch_wall = |g: i32| self.socket_walls.iter().any(|&w| touch(g, w));
        match self.task {
            Task::TransferCube => transfer_reward(TransferContacts {
                right_finger_box: touch(self.right_finger, self.held_object),
                left_finger_box: touch(self.left_finger, self.held_object),
                box_table: touch(self.held_object, self.table),
            }),
            Task::Insertion => insertion_reward(InsertionContacts {
                left_finger_socket: touch_wall(self.left_finger),
                right_finger_peg: touch(self.right_finger, self.held_object),
                peg_table: touch(self.held_object, self.table),
                socket_table: touch_wall(self.table),
                peg_socket: touch_wall(self.held_object),
                peg_pin: touch(self.held_object, self.pin),
            }),
        }
    }
}

/// Per-episode reward bookkeeping.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SuccessTracker {
    /// Highest reward seen this episode.
    pub max_reward: u8,
    /// Current run of consecutive steps at [`MAX_REWARD`].
    pub run_at_max: usize,
    /// Longest such run this episode.
    pub longest_run_at_max: usize,
}

impl SuccessTracker {
    /// Records the reward of one control step.
    pub fn record(&mut self, reward: u8) {
        self.max_reward = self.max_reward.max(reward);
        self.run_at_max = if reward == MAX_REWARD { self.run_at_max + 1 } else { 0 };
        self.longest_run_at_max = self.longest_run_at_max.max(self.run_at_max);
    }

    /// Success as ACT counts it: the episode's maximum reward is 4.
    pub fn success(&self) -> bool {
        self.max_reward == MAX_REWARD
    }

    /// Reward 4 held for at least [`HELD_STEPS`] consecutive steps.
    pub fn held_success(&self) -> bool {
        self.longest_run_at_max >= HELD_STEPS
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transfer_stages() {
        let c = |r, l, t| TransferContacts { right_finger_box: r, left_finger_box: l, box_table: t };
        assert_eq!(transfer_reward(c(false, false, true)), 0);
        assert_eq!(transfer_reward(c(true, false, true)), 1);
        assert_eq!(transfer_reward(c(true, false, false)), 2);
        assert_eq!(transfer_reward(c(true, true, true)), 3);
        assert_eq!(transfer_reward(c(false, true, false)), 4);
    }

    #[test]
    fn insertion_stages() {
        let base = InsertionContacts { left_finger_socket: true, right_finger_peg: true, ..Default::default() };
        assert_eq!(insertion_reward(InsertionContacts::default()), 0);
        assert_eq!(insertion_reward(InsertionContacts { peg_table: true, ..base }), 1);
        assert_eq!(insertion_reward(base), 2);
        assert_eq!(insertion_reward(InsertionContacts { peg_socket: true, ..base }), 3);
        assert_eq!(insertion_reward(InsertionContacts { peg_socket: true, socket_table: true, ..base }), 1);
        assert_eq!(insertion_reward(InsertionContacts { peg_pin: true, peg_table: true, ..Default::default() }), 4);
    }

    #[test]
    fn tracker_counts_held_runs() {
        let mut t = SuccessTracker::default();
        for r in [4, 4, 3, 4, 4, 4, 4, 4, 4, 4, 4, 4] {
            t.record(r);
        }
        assert!(t.success());
        assert_eq!(t.longest_run_at_max, 9);
        assert!(!t.held_success());
        t.record(4);
        assert!(t.held_success());
    }
}
