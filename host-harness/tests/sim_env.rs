//! The joint-space environment: determinism, reset ranges, input errors,
//! episode ends and on-demand rendering.

use host_harness::sim::env::{AlohaEnv, EnvConfig, RenderSettings};
use host_harness::sim::image;
use host_harness::sim::task::{
    gripper_normalize, Task, CUBE_X_RANGE, OBJECT_Y_RANGE, OBJECT_Z, PEG_X_RANGE, SOCKET_X_RANGE, START_ARM_POSE,
};

fn env(task: Task) -> AlohaEnv {
    AlohaEnv::new(task, EnvConfig::default()).unwrap_or_else(|e| panic!("{e:#}"))
}

/// A smooth action sequence that moves every joint and both grippers.
fn wiggle(t: usize) -> [f64; 14] {
    let s = (t as f64 * 0.05).sin();
    let mut a = [0.0; 14];
    for arm in 0..2 {
        let o = arm * 7;
        a[o] = 0.3 * s;
        a[o + 1] = -0.96 + 0.2 * s;
        a[o + 2] = 1.16 - 0.2 * s;
        a[o + 3] = 0.1 * s;
        a[o + 4] = -0.3 + 0.3 * s;
        a[o + 5] = 0.2 * s;
        a[o + 6] = 0.5 + 0.5 * s;
    }
    a
}

fn trajectory(task: Task, seed: u64, steps: usize) -> Vec<Vec<f64>> {
    let mut env = env(task);
    env.reset(seed).unwrap();
    let mut out = vec![env.full_qpos().to_vec()];
    for t in 0..steps {
        env.step(&wiggle(t)).unwrap();
        out.push(env.full_qpos().to_vec());
    }
    out
}

#[test]
fn same_seed_gives_bit_identical_qpos() {
    for task in Task::ALL {
        let a = trajectory(task, 11, 150);
        let b = trajectory(task, 11, 150);
        let bits = |t: &Vec<Vec<f64>>| t.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b), "{task}: same seed, different trajectory");
        let c = trajectory(task, 12, 1);
        assert_ne!(a[0][16..], c[0][16..], "{task}: different seeds should move the objects");
        // The arms really moved (the check is not comparing two frozen states).
        assert!((a[150][0] - a[0][0]).abs() > 0.05, "{task}: waist did not move");
    }
}

#[test]
fn reset_poses_stay_in_range() {
    let within = |v: f64, (lo, hi): (f64, f64)| (lo..=hi).contains(&v);
    let mut transfer = env(Task::TransferCube);
    let mut insertion = env(Task::Insertion);
    let (mut min_x, mut max_x) = (f64::MAX, f64::MIN);
    for seed in 0..300 {
        let obs = transfer.reset(seed).unwrap();
        let q = transfer.object_poses().to_vec();
        assert!(within(q[0], CUBE_X_RANGE) && within(q[1], OBJECT_Y_RANGE), "seed {seed}: cube at {q:?}");
        assert_eq!(&q[2..], &[OBJECT_Z, 1.0, 0.0, 0.0, 0.0]);
        assert_eq!(&transfer.full_qpos()[..16], &START_ARM_POSE);
        assert!((obs.qpos[6] - gripper_normalize(0.02239)).abs() < 1e-12);
        assert!(obs.qvel.iter().all(|&v| v == 0.0));
        min_x = min_x.min(q[0]);
        max_x = max_x.max(q[0]);

        insertion.reset(seed).unwrap();
        let q = insertion.object_poses();
        assert!(within(q[0], PEG_X_RANGE) && within(q[1], OBJECT_Y_RANGE), "seed {seed}: peg at {q:?}");
        assert!(within(q[7], SOCKET_X_RANGE) && within(q[8], OBJECT_Y_RANGE), "seed {seed}: socket at {q:?}");
        assert_eq!(q[9], OBJECT_Z);
    }
    // The draws cover the range rather than sitting at one value.
    assert!(min_x < 0.02 && max_x > 0.18, "cube x spans only [{min_x}, {max_x}]");
}

#[test]
fn bad_actions_and_misuse_give_errors() {
    let mut env = env(Task::TransferCube);
    let err = env.step(&[0.0; 14]).unwrap_err().to_string();
    assert!(err.contains("reset"), "step before reset: {err}");
    env.reset(0).unwrap();
    let err = env.step(&[0.0; 13]).unwrap_err().to_string();
    assert!(err.contains("14") && err.contains("13"), "{err}");
    let mut nan = wiggle(0);
    nan[4] = f64::NAN;
    let err = env.step(&nan).unwrap_err().to_string();
    assert!(err.contains("entry 4") && err.contains("NaN"), "{err}");
    let mut inf = wiggle(0);
    inf[13] = f64::INFINITY;
    let err = env.step(&inf).unwrap_err().to_string();
    assert!(err.contains("action entry 13 is inf (not finite)"), "{err}");
    let err = env.reset_with_objects(&[0.0; 14]).unwrap_err().to_string();
    assert!(err.contains("has 7 object qpos entries, got 14"), "transfer has one object (7 entries): {err}");
    let err = env.reset_with_objects(&[f64::NAN, 0.5, 0.05, 1.0, 0.0, 0.0, 0.0]).unwrap_err().to_string();
    assert!(err.contains("object poses must be finite"), "{err}");
    // A rejected action leaves the episode untouched.
    assert_eq!(env.steps(), 0);
    let bad = EnvConfig { render: RenderSettings::plain(0, 160), ..EnvConfig::default() };
    let err = AlohaEnv::new(Task::Insertion, bad).err().unwrap().to_string();
    assert!(err.contains("cannot render a 0x160 image"), "{err}");
}

#[test]
fn episode_ends_after_its_length_and_idle_arms_score_zero() {
    let config = EnvConfig { episode_len: 30, ..EnvConfig::default() };
    let mut env = AlohaEnv::new(Task::Insertion, config).unwrap();
    let obs = env.reset(5).unwrap();
    let hold = obs.qpos;
    for t in 0..30 {
        let out = env.step(&hold).unwrap();
        assert_eq!(out.reward, 0);
        assert_eq!(out.done, t == 29);
    }
    let err = env.step(&hold).unwrap_err().to_string();
    assert!(err.contains("the episode is over"), "stepping past the end must fail: {err}");
    env.reset(5).unwrap();
    assert!(env.step(&hold).is_ok(), "reset starts a new episode");
}

#[test]
fn rendered_top_frame_shows_the_scene() {
    let config = EnvConfig { render: RenderSettings::plain(120, 160), ..EnvConfig::default() };
    let mut env = AlohaEnv::new(Task::TransferCube, config).unwrap();
    env.reset(1).unwrap();
    let frame = env.render_top().unwrap_or_else(|e| panic!("{e:#}")).to_vec();
    assert_eq!(frame.len(), 120 * 160 * 3);
    assert!(!image::is_uniform(&frame), "blank frame");
    assert!(image::count_strongly_red(&frame) > 5, "the red cube is not visible");
    // Moving the cube changes the picture; the same state renders the same.
    assert_eq!(env.render_top().unwrap(), &frame[..]);
    env.reset(2).unwrap();
    assert_ne!(env.render_top().unwrap(), &frame[..]);
}

/// A snapshot taken mid-episode and restored after a different future
/// continues bit for bit as the uninterrupted run, frames included: the
/// rollout oracle's branches compare choices on the same state.
#[test]
fn a_restored_snapshot_continues_bit_for_bit() {
    for task in [Task::TransferCube, Task::Insertion] {
        let bits = |q: &[f64]| q.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let mut env = env(task);
        env.reset(7).unwrap();
        for t in 0..30 {
            env.step(&wiggle(t)).unwrap();
        }
        let snap = env.snapshot();
        let frame_at_snapshot = env.render_top().unwrap().to_vec();
        let mut straight = Vec::new();
        for t in 30..60 {
            straight.push((bits(&env.step(&wiggle(t)).unwrap().observation.qpos), env.tracker().max_reward));
        }
        let frame_straight = env.render_top().unwrap().to_vec();
        // Another future first, then back to the snapshot (through a reused one).
        let mut reused = env.snapshot();
        env.restore(&snap).unwrap();
        for t in 0..40 {
            env.step(&wiggle(t + 500)).unwrap();
        }
        env.snapshot_into(&mut reused).unwrap();
        env.restore(&snap).unwrap();
        assert_eq!(env.steps(), 30);
        assert_eq!(env.render_top().unwrap(), &frame_at_snapshot[..], "{task:?}: the frame at the snapshot");
        for (t, want) in (30..60).zip(&straight) {
            let got = (bits(&env.step(&wiggle(t)).unwrap().observation.qpos), env.tracker().max_reward);
            assert_eq!(&got, want, "{task:?}: step {t} after restore");
        }
        assert_eq!(env.render_top().unwrap(), &frame_straight[..], "{task:?}: the frame after restore");
        env.restore(&reused).unwrap();
        assert_eq!(env.steps(), 70, "the reused snapshot holds the other future");
    }
}

/// A huge image is refused before MuJoCo sees it: no fatal error (no ERROR
/// line added to MUJOCO_LOG.TXT in the current folder, where other tests'
/// simulations may log warnings), no output file.
#[test]
fn a_huge_render_is_an_error_not_a_mujoco_fatal() {
    use host_harness::sim::snapshot::{render_scene, render_task};
    let dir = std::env::temp_dir().join(format!("huge-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("big.png");
    let log = std::path::Path::new("MUJOCO_LOG.TXT");
    let logged = std::fs::read_to_string(log).unwrap_or_default();
    let huge = RenderSettings::plain(100_000, 100_000);
    let err = format!("{:#}", render_task(Task::TransferCube, 1, "top", huge, &out).unwrap_err());
    assert!(err.contains("each side must be at most 8192 pixels"), "{err}");
    let wide = RenderSettings::plain(64, 1 << 20);
    let scene = host_harness::sim::TRANSFER_CUBE_XML;
    let err = format!("{:#}", render_scene(scene, 0, "top", wide, &out).unwrap_err());
    assert!(err.contains("at most 8192"), "{err}");
    let config = EnvConfig { render: huge, ..EnvConfig::default() };
    let err = format!("{:#}", AlohaEnv::new(Task::Insertion, config).err().unwrap());
    assert!(err.contains("at most 8192"), "{err}");
    assert!(!out.exists());
    let now = std::fs::read_to_string(log).unwrap_or_default();
    let added = now.strip_prefix(logged.as_str()).unwrap_or(&now);
    assert!(!added.lines().any(|l| l.starts_with("ERROR")), "MuJoCo logged a fatal error:\n{added}");
    std::fs::remove_dir_all(&dir).unwrap();
}
