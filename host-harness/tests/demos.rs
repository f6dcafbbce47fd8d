//! Scripted and human-proxy demonstrations: success and holding, a failing
//! variant, early termination, and reproducibility.

use host_harness::demos::scripted::scripted_plan;
use host_harness::demos::{DemoGenerator, DemoOptions, Demonstration, DEFAULT_TRACKING_ITERATIONS};
use host_harness::sim::ee::{EeEnv, DEFAULT_WELD_TORQUESCALE};
use host_harness::sim::env::{AlohaEnv, EarlyTermination, EnvConfig};
use host_harness::sim::reward::HELD_STEPS;
use host_harness::sim::task::{DemoSource, Task, TaskId};

fn generator(task: Task, source: DemoSource) -> DemoGenerator {
    DemoGenerator::new(TaskId { task, source }, DemoOptions::default()).unwrap_or_else(|e| panic!("{e:#}"))
}

#[test]
fn scripted_transfer_reaches_4_and_holds() {
    let mut g = generator(Task::TransferCube, DemoSource::Scripted);
    let demo = g.generate(0).unwrap();
    assert_eq!(demo.len(), 400);
    assert!(demo.success() && demo.held_success(), "rewards {:?}", demo.rewards);
    // Stages come in order: the right grasp (1-2) before the left's (3-4).
    let first = |r: u8| demo.rewards.iter().position(|&x| x >= r).unwrap();
    assert!(first(2) < first(4));
    assert!(demo.tracker.longest_run_at_max >= HELD_STEPS);
    // Ends holding the cube with the left gripper.
    assert_eq!(*demo.rewards.last().unwrap(), 4);
}

#[test]
fn scripted_insertion_reaches_4_and_holds() {
    let mut g = generator(Task::Insertion, DemoSource::Scripted);
    // Seed 2 holds even without tracking compensation (see
    // tracking_compensation_lets_the_replay_reach_the_pin for seeds that do not).
    let demo = g.generate(2).unwrap();
    assert!(demo.ee_max_reward >= Some(3), "the end-effector rollout brings peg and socket together");
    assert!(demo.success() && demo.held_success(), "rewards {:?}", demo.rewards);
    assert!(demo.rewards.iter().any(|&r| r == 2), "both objects are lifted first");
}

#[test]
fn opening_the_gripper_early_never_reaches_4() {
    let mut g = generator(Task::TransferCube, DemoSource::Scripted);
    let objects = Task::TransferCube.sample_object_poses(0);
    let mut ee = EeEnv::new(Task::TransferCube, DEFAULT_WELD_TORQUESCALE).unwrap();
    ee.reset_with_objects(&objects).unwrap();
    let (l, r) = ee.mocap_poses();
    let mut plan = scripted_plan(Task::TransferCube, l, r, &objects);
    // The right gripper opens on its way to the meeting point (t >= 200),
    // dropping the cube before the left arm can take it.
    for w in plan.right.waypoints.iter_mut().filter(|w| w.t >= 200.0) {
        w.gripper = 1.0;
    }
    let demo = g.from_plan(0, &objects, &plan, &vec![[[0.0; 3]; 2]; 400]).unwrap();
    assert!(demo.tracker.max_reward >= 2, "the cube should still be picked up first: {:?}", demo.rewards);
    assert!(demo.tracker.max_reward < 4, "an early release must not count as success: {:?}", demo.rewards);
}

#[test]
fn early_termination_stops_after_the_held_success() {
    let mut g = generator(Task::TransferCube, DemoSource::Scripted);
    let demo = g.generate(1).unwrap();
    assert!(demo.held_success());
    let config = EnvConfig { early_termination: EarlyTermination::OnHeldSuccess, ..EnvConfig::default() };
    let mut env = AlohaEnv::new(Task::TransferCube, config).unwrap();
    env.reset_with_objects(&demo.objects).unwrap();
    let mut steps = 0;
    for a in &demo.action {
        steps += 1;
        if env.step(a).unwrap().done {
            break;
        }
    }
    assert!(env.tracker().held_success());
    assert!(steps < 400, "should stop early, ran {steps} steps");
    assert_eq!(env.tracker().run_at_max, HELD_STEPS, "stops exactly when the hold reaches {HELD_STEPS}");
}

#[test]
fn human_proxy_demos_differ_from_scripted_and_mostly_succeed() {
    let mut scripted = generator(Task::TransferCube, DemoSource::Scripted);
    let mut human = generator(Task::TransferCube, DemoSource::HumanProxy);
    let s = scripted.generate(4).unwrap();
    let h = human.generate(4).unwrap();
    assert_eq!(s.objects, h.objects, "same seed, same object poses");
    let diff: f64 = s.action.iter().zip(&h.action).map(|(a, b)| (a[0] - b[0]).abs()).sum::<f64>() / 400.0;
    assert!(diff > 1e-3, "human-proxy actions should differ from scripted ones (mean |d waist| {diff})");
    assert_eq!(h, human.generate(4).unwrap(), "human-proxy episodes are reproducible from the seed");
    let ok = (0..6).filter(|&seed| human.generate(seed).unwrap().success()).count();
    assert!(ok >= 3, "only {ok}/6 human-proxy transfers succeeded");

    let mut insertion = generator(Task::Insertion, DemoSource::HumanProxy);
    assert_eq!(insertion.generate(0).unwrap().len(), 500, "insertion human episodes are 500 steps");
}

#[test]
fn weld_torquescale_is_the_lever_on_the_mujoco3_pitfall() {
    // The file leaves torquescale at MuJoCo's default of 1, at eq_data index 10.
    let path = host_harness::sim::scene_path(Task::TransferCube.ee_scene()).unwrap();
    let model = mujoco_rs::prelude::MjModel::from_xml(&path).unwrap();
    for row in model.eq_data() {
        assert_eq!(row[host_harness::sim::ee::WELD_TORQUESCALE_INDEX], 1.0, "eq_data row {row:?}");
    }
    let ee = EeEnv::new(Task::TransferCube, 7.5).unwrap();
    assert!(ee.weld_data().iter().all(|r| r[host_harness::sim::ee::WELD_TORQUESCALE_INDEX] == 7.5));

    // Measured: at 1 the cube slips out of the pitched gripper on seed 1;
    // the chosen default carries it through the hand-over.
    let id = TaskId { task: Task::TransferCube, source: DemoSource::Scripted };
    let weak = DemoOptions { weld_torquescale: 1.0, ..DemoOptions::default() };
    assert!(!DemoGenerator::new(id, weak).unwrap().generate(1).unwrap().success());
    assert!(DemoGenerator::new(id, DemoOptions::default()).unwrap().generate(1).unwrap().held_success());
}

/// Root-mean-square arm-joint error over the episode between the joint
/// targets `reference[t]` and the state the replay reached after step `t`.
fn rms_tracking_error(reference: &[[f64; 14]], demo: &Demonstration) -> f64 {
    let n = demo.len();
    let sq: Vec<f64> = (0..n - 1)
        .flat_map(|t| [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12].map(|j| (reference[t][j] - demo.qpos[t + 1][j]).powi(2)))
        .collect();
    (sq.iter().sum::<f64>() / sq.len() as f64).sqrt()
}

#[test]
fn tracking_compensation_lets_the_replay_reach_the_pin() {
    assert!(DEFAULT_TRACKING_ITERATIONS >= 1, "compensation is on by default");
    let id = TaskId { task: Task::Insertion, source: DemoSource::Scripted };
    let mut raw = DemoGenerator::new(id, DemoOptions { tracking_iterations: 0, ..DemoOptions::default() }).unwrap();
    let mut compensated = generator(Task::Insertion, DemoSource::Scripted);
    // Measured: without compensation these seeds stop at reward 2, the peg
    // held a millimetre or so short of the pin.
    for seed in [1, 3] {
        let before = raw.generate(seed).unwrap();
        let after = compensated.generate(seed).unwrap();
        assert_eq!(before.ee_max_reward, Some(4), "seed {seed}: the end-effector rollout inserts");
        assert!(!before.success(), "seed {seed}: ACT's raw replay should miss the pin: {:?}", before.rewards);
        assert!(after.success() && after.held_success(), "seed {seed}: {:?}", after.rewards);
        assert_eq!(*after.rewards.last().unwrap(), 4, "seed {seed}: the peg stays on the pin");

        // The raw replay's actions are ACT's joint trajectory (the reference);
        // compensation removes most of the tracking error against it.
        let reference = &before.action;
        let (e_before, e_after) = (rms_tracking_error(reference, &before), rms_tracking_error(reference, &after));
        eprintln!("seed {seed}: RMS tracking error raw {e_before:.5}, compensated {e_after:.5} rad");
        assert!(e_before > 2e-3, "seed {seed}: raw RMS tracking error {e_before}");
        assert!(e_after < 0.2 * e_before, "seed {seed}: compensated {e_after} vs raw {e_before}");
        assert!(after.tracking_error < before.tracking_error);

        // Only the arm targets change; the grippers keep the commanded values.
        for (a, r) in after.action.iter().zip(reference) {
            assert_eq!((a[6], a[13]), (r[6], r[13]));
        }
        // The demonstration is the replay of the actions it records.
        let again = compensated.replay(seed, &after.objects, &after.action).unwrap();
        assert_eq!((&again.qpos, &again.rewards), (&after.qpos, &after.rewards));
    }
}
