//! The long-running commands as a user runs them, as separate processes:
//!
//! - killed with SIGKILL at random moments, then resumed, each of `eval`,
//!   `record`, `train-act` and `train-selector` ends with the files of an
//!   uninterrupted run (no lost or duplicated episode, no half-written file
//!   taken as valid);
//! - three `eval --shard I/3` processes side by side, merged, equal one
//!   process;
//! - an MCU eval killed with SIGKILL, SIGTERM or SIGINT takes its QEMU with it.
//!
//! Kills per command: [`KILLS`], at moments drawn from a seeded generator.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use host_harness::act::config::Preset;
use host_harness::act::policy::{ActPolicy, CheckpointConfig, Normalization};
use host_harness::dataset::read_episode;
use host_harness::eval::schema::EvalDoc;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// SIGKILLs per command before the run is let finish.
const KILLS: usize = 3;

const TASK: &str = "sim_transfer_cube_scripted";

fn harness() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_host-harness"));
    cmd.env("OMP_NUM_THREADS", "1").stdout(Stdio::null()).stderr(Stdio::piped());
    cmd
}

/// Runs `args` to the end; panics with its stderr when it fails.
fn finish(args: &[String]) {
    let out = harness().args(args).output().unwrap();
    assert!(out.status.success(), "host-harness {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
}

/// Starts `args`, kills it after `delay` with SIGKILL (if still running);
/// returns whether it was killed.
fn kill_after(args: &[String], delay: Duration) -> bool {
    let mut child = harness().args(args).stderr(Stdio::null()).spawn().unwrap();
    let started = Instant::now();
    while started.elapsed() < delay {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    true
}

/// Kills `args` (with `--resume` once `resumable()` says there is a run to
/// continue) [`KILLS`] times at random moments below `max_delay`, then lets
/// it finish. Returns the kills that landed before the process ended.
fn kill_then_resume(args: &[String], resumable: impl Fn() -> bool, max_delay: Duration, seed: u64) -> usize {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let with_resume = |base: &[String]| -> Vec<String> {
        let mut a = base.to_vec();
        if resumable() {
            a.push("--resume".into());
        }
        a
    };
    let mut landed = 0;
    for _ in 0..KILLS {
        let delay = Duration::from_millis(rng.gen_range(300..max_delay.as_millis() as u64));
        landed += usize::from(kill_after(&with_resume(args), delay));
    }
    finish(&with_resume(args));
    landed
}

struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("processes-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
    fn join(&self, p: &str) -> PathBuf {
        self.0.join(p)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// An untrained smoke-preset ACT for the task.
fn smoke_act(dir: &Path) {
    tch::manual_seed(21);
    let preset = Preset::load("smoke").unwrap();
    let policy = ActPolicy::new(&preset.model, Normalization::identity(), tch::Device::Cpu).unwrap();
    let mut config = CheckpointConfig::new(preset.model.clone(), Normalization::identity());
    config.task = TASK.to_string();
    policy.save(dir, &config).unwrap();
}

fn s(text: &str) -> String {
    text.to_string()
}

fn eval_args(act: &Path, out: &Path, episodes: usize) -> Vec<String> {
    vec![
        s("eval"),
        format!("--task={TASK}"),
        format!("--act={}", act.display()),
        s("--policies=fixed_k100,fixed_k30"),
        format!("--episodes={episodes}"),
        format!("--out={}", out.display()),
    ]
}

#[test]
fn a_killed_eval_resumes_to_the_uninterrupted_file() {
    let dir = Scratch::new("eval");
    let act = dir.join("act");
    smoke_act(&act);
    let whole = dir.join("whole.json");
    finish(&eval_args(&act, &whole, 12));
    let killed = dir.join("killed.json");
    let landed = kill_then_resume(&eval_args(&act, &killed, 12), || killed.exists(), Duration::from_secs(8), 1);
    println!("eval: {landed} of {KILLS} kills landed");
    assert_eq!(EvalDoc::load(&killed).unwrap().to_text().unwrap(), EvalDoc::load(&whole).unwrap().to_text().unwrap());
}

#[test]
fn three_shard_processes_merge_to_one_process() {
    let dir = Scratch::new("shards");
    let act = dir.join("act");
    smoke_act(&act);
    let single = dir.join("single.json");
    finish(&eval_args(&act, &single, 7));
    let out = dir.join("eval.json");
    let children: Vec<_> = (0..3)
        .map(|i| {
            let mut args = eval_args(&act, &out, 7);
            args.push(format!("--shard={i}/3"));
            harness().args(&args).spawn().unwrap()
        })
        .collect();
    for child in children {
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let shards: Vec<String> =
        (0..3).map(|i| dir.join(&format!("eval.shard-{i}-of-3.json")).display().to_string()).collect();
    let mut merge = vec![s("merge"), format!("--out={}", out.display())];
    merge.extend(shards);
    finish(&merge);
    assert_eq!(EvalDoc::load(&out).unwrap().to_text().unwrap(), EvalDoc::load(&single).unwrap().to_text().unwrap());
}

fn record_args(out: &Path, episodes: usize) -> Vec<String> {
    vec![
        s("record"),
        format!("--task={TASK}"),
        format!("--episodes={episodes}"),
        format!("--out={}", out.display()),
        s("--height=48"),
        s("--width=64"),
    ]
}

/// The episodes of a dataset folder, in order.
fn episodes_of(dir: &Path) -> Vec<host_harness::dataset::Episode> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.retain(|p| p.extension().is_some_and(|e| e == "hdf5"));
    files.sort_by_key(|p| {
        p.file_stem().unwrap().to_string_lossy().trim_start_matches("episode_").parse::<usize>().unwrap()
    });
    files.iter().map(|p| read_episode(p, None).unwrap()).collect()
}

#[test]
fn killed_recording_and_training_resume_to_the_uninterrupted_files() {
    let dir = Scratch::new("train");
    let data = dir.join("data");
    finish(&record_args(&data, 4));
    let killed_data = dir.join("killed-data");
    let has_episodes = || {
        std::fs::read_dir(&killed_data).is_ok_and(|mut d| {
            d.any(|e| {
                e.is_ok_and(|e| {
                    e.file_name().to_string_lossy().ends_with(".hdf5")
                        && !e.file_name().to_string_lossy().starts_with('.')
                })
            })
        })
    };
    let landed = kill_then_resume(&record_args(&killed_data, 4), has_episodes, Duration::from_secs(6), 2);
    println!("record: {landed} of {KILLS} kills landed");
    assert_eq!(episodes_of(&killed_data), episodes_of(&data), "the resumed recording differs");
    let leftovers: Vec<_> = std::fs::read_dir(&killed_data)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .filter(|n| n.to_string_lossy().starts_with('.'))
        .collect();
    assert!(
        leftovers.is_empty() || leftovers.iter().all(|n| n.to_string_lossy().ends_with(".partial")),
        "{leftovers:?}"
    );

    let train_act = |out: &Path| -> Vec<String> {
        vec![
            s("train-act"),
            format!("--task={TASK}"),
            s("--preset=smoke"),
            format!("--data={}", data.display()),
            format!("--out={}", out.display()),
        ]
    };
    let whole = dir.join("act-whole");
    finish(&train_act(&whole));
    let killed = dir.join("act-killed");
    let landed = kill_then_resume(
        &train_act(&killed),
        || killed.join("last/train_state.json").exists(),
        Duration::from_secs(8),
        3,
    );
    println!("train-act: {landed} of {KILLS} kills landed");
    for file in ["last/model.safetensors", "last/optimizer.safetensors", "best/model.safetensors"] {
        assert!(
            std::fs::read(whole.join(file)).unwrap() == std::fs::read(killed.join(file)).unwrap(),
            "{file} differs"
        );
    }

    let train_selector = |out: &Path| -> Vec<String> {
        vec![
            s("train-selector"),
            format!("--task={TASK}"),
            format!("--act={}", whole.join("best").display()),
            s("--preset=smoke"),
            s("--iterations=3"),
            format!("--out={}", out.display()),
        ]
    };
    let whole_sel = dir.join("sel-whole");
    finish(&train_selector(&whole_sel));
    let killed_sel = dir.join("sel-killed");
    let landed = kill_then_resume(
        &train_selector(&killed_sel),
        || killed_sel.join("selector.json").exists(),
        Duration::from_secs(20),
        4,
    );
    println!("train-selector: {landed} of {KILLS} kills landed");
    for file in ["selector.safetensors", "optimizer.safetensors", "features.safetensors"] {
        assert!(
            std::fs::read(whole_sel.join(file)).unwrap() == std::fs::read(killed_sel.join(file)).unwrap(),
            "{file} differs"
        );
    }
}

/// The QEMU children of process `parent` that are alive (not zombies).
fn qemu_children(parent: u32) -> Vec<u32> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        // pid (comm) state ppid ...: comm may hold spaces, so split after the last ')'.
        let Some((head, rest)) = stat.rsplit_once(')') else { continue };
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let (state, ppid) = (fields.first().copied(), fields.get(1).and_then(|p| p.parse::<u32>().ok()));
        if head.contains("qemu-system-arm") && ppid == Some(parent) && state != Some("Z") {
            found.push(pid);
        }
    }
    found
}

/// True while process `pid` runs (a zombie has stopped running).
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .is_ok_and(|stat| stat.rsplit_once(')').is_some_and(|(_, rest)| !rest.trim_start().starts_with('Z')))
}

#[test]
fn a_killed_mcu_eval_takes_its_qemu_with_it() {
    let dir = Scratch::new("qemu");
    let act = dir.join("act");
    smoke_act(&act);
    for (i, signal) in [libc::SIGKILL, libc::SIGTERM, libc::SIGINT].into_iter().enumerate() {
        // Each run in its own folder: a killed run's console log stays beside its file.
        let out = dir.join(&format!("{i}/eval.json"));
        let mut args = eval_args(&act, &out, 50);
        args[3] = s("--policies=stale_mcu_cut_0.05_k100");
        let mut child = harness().args(&args).spawn().unwrap();
        let started = Instant::now();
        let qemu = loop {
            let found = qemu_children(child.id());
            if let Some(&pid) = found.first() {
                break pid;
            }
            if child.try_wait().unwrap().is_some() {
                let out = child.wait_with_output().unwrap();
                panic!("the eval ended before QEMU started: {}", String::from_utf8_lossy(&out.stderr));
            }
            assert!(started.elapsed() < Duration::from_secs(120), "QEMU did not start");
            std::thread::sleep(Duration::from_millis(50));
        };
        // SAFETY: a signal to the child this test spawned and has not reaped.
        assert_eq!(unsafe { libc::kill(child.id() as i32, signal) }, 0);
        child.wait().unwrap();
        let killed = Instant::now();
        while running(qemu) && killed.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(!running(qemu), "signal {signal}: QEMU {qemu} still runs after its harness died");
    }
}
