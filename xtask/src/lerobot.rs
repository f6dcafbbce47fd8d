//! `cargo xtask lerobot-fixtures`: the LeRobot fixtures of
//! `host-harness/tests/lerobot.rs` and `tests/lerobot_dataset.rs`, written
//! by lerobot 0.6.1 itself (`xtask/lerobot/make_fixtures.py`).
//!
//! lerobot 0.6.1 needs Python >= 3.12 and torch < 2.12, so it lives in a
//! throwaway venv, `target/lerobot-venv`, apart from the project's
//! libtorch 2.13. The generator also checks the round trip
//! `import-lerobot` -> `export-lerobot` -> LeRobot's `from_pretrained`, and
//! records it in `roundtrip.json`. CI does not run this: the tests read the
//! committed files, with no Python.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};
use guarded_io::child::dies_with_parent;
use guarded_io::Output;

use crate::outputs::{fresh_folder, owned_file, result_file};
use crate::peers::{median, read_report, run};
use crate::pins::LEROBOT;

/// What the venv holds beside lerobot (installed without its
/// dependencies, which are these): torch and torchvision as lerobot 0.6.1
/// bounds them, then lerobot's own requirements and its `dataset` extra
/// (torchcodec left out: the generator encodes with PyAV).
pub const REQUIREMENTS: &[&str] = &[
    "torch==2.11.0",
    "torchvision==0.26.0",
    "numpy==2.2.6",
    "opencv-python-headless>=4.9,<4.14",
    "Pillow>=10,<13",
    "einops>=0.8,<0.9",
    "draccus>=0.11.6,<0.12",
    "huggingface-hub>=1.6,<2",
    "requests>=2.32,<3",
    "gymnasium>=1.1.1,<2",
    "safetensors>=0.4.3,<1",
    "packaging>=24.2,<26",
    "termcolor>=2.4,<4",
    "tqdm>=4.66,<5",
    "cmake>=3.29.0.1,<4.2",
    "setuptools>=71,<82",
    "datasets>=4.8,<5",
    "pandas>=2,<3",
    "pyarrow>=21,<30",
    "av>=15,<16",
    "jsonlines>=4,<5",
];

/// The folder the fixtures are written to.
pub const FIXTURE_DIR: &str = "host-harness/tests/fixtures/lerobot";

/// A Python >= 3.12: `$LEROBOT_PYTHON`, `python3.12` / `python3.13` on the
/// PATH, or one under pyenv.
fn python() -> Result<PathBuf> {
    if let Ok(p) = std::env::var("LEROBOT_PYTHON") {
        return Ok(PathBuf::from(p));
    }
    // A pyenv shim is on the PATH whether or not its version is active: ask it.
    let works = |p: &Path| Command::new(p).arg("--version").output().is_ok_and(|o| o.status.success());
    for name in ["python3.12", "python3.13"] {
        if let Some(p) = crate::setup::which(name).filter(|p| works(p)) {
            return Ok(p);
        }
    }
    let pyenv = std::env::var("HOME").map(|h| PathBuf::from(h).join(".pyenv/versions")).unwrap_or_default();
    let mut found: Vec<PathBuf> = std::fs::read_dir(&pyenv)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| {
            e.file_name().to_string_lossy().starts_with("3.12") || e.file_name().to_string_lossy().starts_with("3.13")
        })
        .map(|e| e.path().join("bin/python3"))
        .filter(|p| works(p))
        .collect();
    found.sort();
    found.into_iter().next().context(
        "lerobot 0.6.1 needs Python >= 3.12 and none was found (python3.12, python3.13, ~/.pyenv/versions/3.1[23]*); set LEROBOT_PYTHON",
    )
}

/// Creates the venv unless its stamp says it holds these pins.
pub fn ensure_venv(root: &Path) -> Result<PathBuf> {
    let venv = root.join("target/lerobot-venv");
    let stamp = venv.join("lerobot-installed.txt");
    let want = format!("{} {} {REQUIREMENTS:?}", LEROBOT.file, LEROBOT.sha256);
    if std::fs::read_to_string(&stamp).is_ok_and(|s| s == want) {
        return Ok(venv);
    }
    let python = python()?;
    println!(
        "lerobot-fixtures: creating {} with {} (torch 2.11 with its CUDA wheels: about 5 GB)",
        venv.display(),
        python.display()
    );
    // --clear: a venv of other pins (or a half-made one) starts empty.
    run(Command::new(&python).args(["-m", "venv", "--clear"]).arg(&venv), "python -m venv")?;
    let pip = venv.join("bin/pip");
    run(Command::new(&pip).args(["install", "-q"]).args(REQUIREMENTS), "pip install")?;
    let wheels = crate::setup::wheel_cache(root)?;
    let wheel = wheels.join(LEROBOT.file);
    if !wheel.exists() {
        run(
            Command::new(&pip).args(["download", "-q", "--no-deps", "-d"]).arg(&wheels).arg(LEROBOT.requirement),
            "pip download lerobot",
        )?;
    }
    crate::setup::check_wheel(&wheel, &LEROBOT)?;
    run(Command::new(&pip).args(["install", "-q", "--no-deps"]).arg(&wheel), "pip install lerobot")?;
    owned_file(&stamp, want.as_bytes())?;
    Ok(venv)
}

/// Writes the fixtures, checks the round trip through LeRobot, and prints
/// what it wrote.
pub fn fixtures(root: &Path) -> Result<()> {
    let venv = ensure_venv(root)?;
    run(crate::cargo().args(["build", "--release", "-p", "host-harness"]), "cargo build host-harness")?;
    let out = root.join(FIXTURE_DIR);
    let work = root.join("target/lerobot-fixtures");
    run(
        dies_with_parent(&mut Command::new(venv.join("bin/python")))
            .arg(root.join("xtask/lerobot/make_fixtures.py"))
            .arg("--out")
            .arg(&out)
            .arg("--work")
            .arg(&work)
            .arg("--dataset")
            .arg("--roundtrip")
            .arg(root.join("target/release/host-harness"))
            .env("OMP_NUM_THREADS", "1"),
        "make_fixtures.py",
    )?;
    println!("lerobot-fixtures: wrote {}", out.display());
    Ok(())
}

/// What the venv needs beside lerobot to run `lerobot-eval` on gym-aloha
/// (gym-aloha itself goes in without its dependencies: its pins would pull
/// an old MuJoCo).
pub const EVAL_REQUIREMENTS: &[&str] = &["mujoco==3.17.0", "dm_control==1.0.50", "imageio>=2.34,<3"];
/// Installed without dependencies.
pub const EVAL_NO_DEPS: &[&str] = &["gym-aloha==0.1.5"];

/// Adds gym-aloha and its simulator to the venv unless its stamp says so.
pub fn ensure_eval_packages(venv: &Path) -> Result<()> {
    let stamp = venv.join("lerobot-eval-installed.txt");
    let want = format!("{EVAL_REQUIREMENTS:?} {EVAL_NO_DEPS:?}");
    if std::fs::read_to_string(&stamp).is_ok_and(|s| s == want) {
        return Ok(());
    }
    let pip = venv.join("bin/pip");
    run(Command::new(&pip).args(["install", "-q"]).args(EVAL_REQUIREMENTS), "pip install (lerobot-eval's simulator)")?;
    run(Command::new(&pip).args(["install", "-q", "--no-deps"]).args(EVAL_NO_DEPS), "pip install gym-aloha")?;
    owned_file(&stamp, want.as_bytes())
}

/// Threads of both sides of the eval race.
const EVAL_THREADS: &str = "2";

/// The first seed of both races (outside the demo, test and validation ranges).
const RACE_SEED: u64 = 900_000;

/// The key of `bench-peers --lerobot-eval`'s summary in results/bench/peers.json.
const EVAL_KEY: &str = "lerobot_eval";
/// The key of `bench-peers --lerobot-equal`'s summary there.
const EQUAL_KEY: &str = "lerobot_equal_work";
/// Both: plain `bench-peers` rewrites peers.json and keeps these.
pub const RACE_KEYS: [&str; 2] = [EVAL_KEY, EQUAL_KEY];

/// LeRobot's fixture ACT on both sides: a release host-harness, and the
/// fixture policy imported (`act`) and exported back for LeRobot
/// (`exported`), in a fresh `target/peers/<name>` (locked while `_work`
/// lives).
pub struct FixtureAct {
    pub harness: PathBuf,
    pub work: PathBuf,
    _work: Output,
    pub act: PathBuf,
    pub exported: PathBuf,
}

impl FixtureAct {
    /// Builds host-harness and imports and exports the fixture in scratch folder `name`.
    pub fn prepare(root: &Path, name: &str) -> Result<Self> {
        run(crate::cargo().args(["build", "--release", "-p", "host-harness"]), "cargo build host-harness")?;
        let harness = root.join("target/release/host-harness");
        let work = root.join("target/peers").join(name);
        let _work = fresh_folder(&work)?;
        let (act, exported) = (work.join("act"), work.join("exported"));
        let policy = root.join(FIXTURE_DIR).join("policy");
        run(
            dies_with_parent(&mut Command::new(&harness))
                .arg("import-lerobot")
                .arg("--policy")
                .arg(&policy)
                .arg("--out")
                .arg(&act),
            "import-lerobot",
        )?;
        run(
            dies_with_parent(&mut Command::new(&harness))
                .arg("export-lerobot")
                .arg("--act")
                .arg(&act)
                .arg("--out")
                .arg(&exported),
            "export-lerobot",
        )?;
        Ok(Self { harness, work, _work, act, exported })
    }
}

/// What both races against LeRobot start from: their results opened, the
/// venv, and the fixture ACT on both sides.
struct Race {
    out: RaceOutputs,
    venv: PathBuf,
    harness: PathBuf,
    work: PathBuf,
    _work: Output,
    act: PathBuf,
    exported: PathBuf,
}

impl Race {
    /// Prepares the race of scratch folder `name` whose detail goes to
    /// `results/bench/<file>.json`.
    fn prepare(root: &Path, name: &str, file: &str) -> Result<Self> {
        let out = RaceOutputs::open(root, file)?;
        let venv = ensure_venv(root)?;
        ensure_eval_packages(&venv)?;
        let FixtureAct { harness, work, _work, act, exported } = FixtureAct::prepare(root, name)?;
        Ok(Self { out, venv, harness, work, _work, act, exported })
    }
}

/// A race's results, checked and locked before it runs: its detail file
/// and results/bench/peers.json, whose other keys are kept.
struct RaceOutputs {
    detail: Output,
    peers: Output,
    report: serde_json::Value,
}

impl RaceOutputs {
    fn open(root: &Path, file: &str) -> Result<Self> {
        let bench = root.join("results/bench");
        let detail = result_file(&bench.join(format!("{file}.json")))?;
        let peers = result_file(&bench.join("peers.json"))?;
        let report = read_report(peers.path())?;
        Ok(Self { detail, peers, report })
    }

    /// Writes `result` to the detail file and `summary` into peers.json
    /// under `key`; returns the detail file's path.
    fn write(mut self, key: &str, result: &serde_json::Value, summary: serde_json::Value) -> Result<PathBuf> {
        self.detail.write_json(result)?;
        self.report[key] = summary;
        self.peers.write_json(&self.report)?;
        Ok(self.detail.path().to_path_buf())
    }
}

/// Runs `cmd` (which dies with xtask) and returns its wall time in seconds
/// and its stdout.
fn timed(cmd: &mut Command, what: &str) -> Result<(f64, String)> {
    let start = std::time::Instant::now();
    let out = dies_with_parent(cmd).output().with_context(|| format!("cannot start {what}"))?;
    let wall = start.elapsed().as_secs_f64();
    if !out.status.success() {
        bail!("{what} failed ({}):\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    }
    Ok((wall, String::from_utf8_lossy(&out.stdout).to_string()))
}

/// Runs the peer script `cmd` and reads the JSON object it prints as its
/// last line (no output at all is an error naming the empty line).
fn peer_json(cmd: &mut Command, what: &str) -> Result<serde_json::Value> {
    let (_, out) = timed(cmd, what)?;
    let line = out.lines().last().unwrap_or_default();
    serde_json::from_str(line).with_context(|| format!("{what} printed {line:?} as its last line, not a JSON object"))
}

/// `cargo xtask bench-peers --lerobot-eval [--episodes N] [--lerobot-episodes N]`:
/// the fixture's LeRobot ACT, imported, evaluated on transfer-cube by
/// `host-harness eval` (fixed_k100, as LeRobot's n_action_steps = 100
/// executes it) and by LeRobot (its eval loop with no video, and the
/// `lerobot-eval` command as shipped), at 480x640 and 2 threads on each
/// side. Writes `results/bench/lerobot_eval.json` and its summary into
/// `results/bench/peers.json` (key `lerobot_eval`).
pub fn bench_eval(root: &Path, rust_episodes: usize, peer_episodes: usize) -> Result<()> {
    let Race { out, venv, harness, work, _work, act, exported } = Race::prepare(root, "lerobot", "lerobot_eval")?;
    let seed = RACE_SEED;
    let env = |cmd: &mut Command| {
        cmd.env("OMP_NUM_THREADS", EVAL_THREADS).env("MKL_NUM_THREADS", EVAL_THREADS).env("MUJOCO_GL", "egl");
    };

    println!("bench-peers: host-harness eval, {rust_episodes} episodes");
    let mut rust = Command::new(&harness);
    // Native numerics at the peer's thread count: a speed race, like for like.
    rust.args(["--numerics", "native", "--threads", EVAL_THREADS, "eval"])
        .args(["--task", "sim_transfer_cube_scripted", "--policies", "fixed_k100"])
        .arg("--act")
        .arg(&act)
        .args(["--episodes", &rust_episodes.to_string(), "--seed-start", &seed.to_string()])
        .arg("--out")
        .arg(work.join("eval.json"));
    env(&mut rust);
    let (rust_wall, _) = timed(&mut rust, "host-harness eval")?;

    let script = root.join("xtask/peers/lerobot_eval_bench.py");
    let peer = |mode: &str| -> Result<serde_json::Value> {
        println!("bench-peers: LeRobot ({mode}), {peer_episodes} episodes");
        let mut cmd = Command::new(venv.join("bin/python"));
        cmd.arg(&script)
            .args(["--mode", mode, "--episodes", &peer_episodes.to_string(), "--seed", &seed.to_string()])
            .arg("--policy")
            .arg(&exported)
            .arg("--work")
            .arg(&work)
            .args(["--threads", EVAL_THREADS]);
        env(&mut cmd);
        peer_json(&mut cmd, "lerobot_eval_bench.py")
    };
    let lerobot_loop = peer("loop")?;
    let lerobot_cli = peer("cli")?;

    let per_minute = |episodes: usize, seconds: f64| episodes as f64 * 60.0 / seconds;
    let rust_rate = per_minute(rust_episodes, rust_wall);
    let loop_s =
        lerobot_loop["loop_s"].as_f64().context("loop_s")? + lerobot_loop["setup_s"].as_f64().context("setup_s")?;
    let loop_rate = per_minute(peer_episodes, loop_s);
    let cli_rate = per_minute(peer_episodes, lerobot_cli["wall_s"].as_f64().context("wall_s")?);
    let result = serde_json::json!({
        "what": "the fixture's random-weight LeRobot ACT (lerobot 0.6.1 save_pretrained), imported by import-lerobot; \
                 LeRobot runs its export-lerobot round trip (outputs identical, see host-harness/tests/fixtures/lerobot/roundtrip.json). \
                 Success is 0 on both sides: a speed comparison only.",
        "goal": "host-harness eval >= 3x LeRobot's episodes per minute at equal settings",
        "settings": {
            "task": "transfer cube, scripted initial poses (host-harness sim_transfer_cube_scripted, gym-aloha AlohaTransferCube-v0)",
            "episode_steps": 400,
            "image": [480, 640],
            "threads": EVAL_THREADS,
            "mujoco_gl": "egl (Mesa, CPU)",
            "execution": "100 actions per chunk: LeRobot's n_action_steps = 100, host-harness's fixed_k100",
            "seeds_from": seed,
            "rendering": "both with the scene's shadows and 4x MSAA (the imported policy's render_as_shipped; gym-aloha's renderer as shipped); \
                          host-harness renders the top camera when ACT is queried (4 times an episode), gym-aloha's env.step renders its cameras every step",
            "timing": "wall clock of the whole command for host-harness eval (process start, ACT load included); \
                       LeRobot loop: policy and env setup plus eval_policy; lerobot-eval: the whole command",
        },
        "host_harness": {"episodes": rust_episodes, "wall_s": rust_wall, "episodes_per_minute": rust_rate},
        "lerobot_loop": {"episodes_per_minute": loop_rate, "detail": lerobot_loop},
        "lerobot_eval_cli": {"episodes_per_minute": cli_rate, "detail": lerobot_cli},
        "ratio_vs_lerobot_loop": rust_rate / loop_rate,
        "ratio_vs_lerobot_eval_cli": rust_rate / cli_rate,
    });
    let summary = serde_json::json!({
        "settings": result["settings"],
        "host_harness_episodes_per_minute": rust_rate,
        "lerobot_loop_episodes_per_minute": loop_rate,
        "lerobot_eval_cli_episodes_per_minute": cli_rate,
        "ratio_vs_lerobot_loop": rust_rate / loop_rate,
        "ratio_vs_lerobot_eval_cli": rust_rate / cli_rate,
        "goal": result["goal"],
        "detail": "results/bench/lerobot_eval.json",
    });
    let detail = out.write(EVAL_KEY, &result, summary)?;
    println!(
        "bench-peers: episodes per minute: host-harness {rust_rate:.2}, LeRobot loop {loop_rate:.3}, lerobot-eval {cli_rate:.3}: \
         {:.1}x and {:.1}x (goal >= 3x); wrote {}",
        rust_rate / loop_rate,
        rust_rate / cli_rate,
        detail.display()
    );
    Ok(())
}

/// Threads of each side of the equal-work race.
const EQUAL_THREADS: &str = "1";

/// What runs ACT on the host side of the equal-work race, one command each.
const EQUAL_KERNELS: &[&str] = &["aten", "openvino"];

/// The host side of one equal-work round: `host-harness eval` of `act`
/// with `kernels`, native numerics at one thread (a speed race, like for
/// like), into `out` (replaced each round).
fn equal_eval(harness: &Path, act: &Path, kernels: &str, episodes: usize, out: &Path) -> Command {
    let mut cmd = Command::new(harness);
    cmd.args(["--numerics", "native", "--threads", EQUAL_THREADS, "--act-kernels", kernels, "eval"])
        .args(["--task", "sim_transfer_cube_scripted", "--policies", "fixed_k100"])
        .arg("--act")
        .arg(act)
        .args(["--episodes", &episodes.to_string(), "--seed-start", &RACE_SEED.to_string()])
        .arg("--out")
        .arg(out)
        .arg("--replace");
    cmd
}

pub fn bench_equal(root: &Path, rust_episodes: usize, peer_episodes: usize, rounds: usize) -> Result<()> {
    anyhow::ensure!(rust_episodes > 0 && peer_episodes > 0 && rounds > 0, "episodes and rounds must be positive");
    let Race { out, venv, harness, work, _work, act, exported } =
        Race::prepare(root, "lerobot-equal", "lerobot_equal")?;
    let env = |cmd: &mut Command| {
        cmd.env("OMP_NUM_THREADS", EQUAL_THREADS).env("MKL_NUM_THREADS", EQUAL_THREADS).env("MUJOCO_GL", "egl");
    };
    let per_minute = |episodes: usize, seconds: f64| episodes as f64 * 60.0 / seconds;
    let mut host: Vec<(String, Vec<f64>)> = EQUAL_KERNELS.iter().map(|k| (k.to_string(), Vec::new())).collect();
    let (mut peer_rates, mut peer_details) = (Vec::new(), Vec::new());
    for round in 0..rounds {
        for (kernels, rates) in &mut host {
            println!(
                "bench-peers: round {}/{rounds}: host-harness eval ({kernels}), {rust_episodes} episodes",
                round + 1
            );
            let mut cmd =
                equal_eval(&harness, &act, kernels, rust_episodes, &work.join(format!("eval_{kernels}.json")));
            env(&mut cmd);
            let (wall, _) = timed(&mut cmd, "host-harness eval")?;
            rates.push(per_minute(rust_episodes, wall));
        }
        println!("bench-peers: round {}/{rounds}: LeRobot equal-work loop, {peer_episodes} episodes", round + 1);
        let mut cmd = Command::new(venv.join("bin/python"));
        cmd.arg(root.join("xtask/peers/lerobot_eval_bench.py"))
            .args(["--mode", "equal", "--episodes", &peer_episodes.to_string(), "--seed", &RACE_SEED.to_string()])
            .arg("--policy")
            .arg(&exported)
            .arg("--work")
            .arg(&work)
            .args(["--threads", EQUAL_THREADS]);
        env(&mut cmd);
        let detail = peer_json(&mut cmd, "lerobot_eval_bench.py --mode equal")?;
        let seconds = detail["loop_s"].as_f64().context("loop_s")? + detail["setup_s"].as_f64().context("setup_s")?;
        peer_rates.push(per_minute(peer_episodes, seconds));
        peer_details.push(detail);
    }

    let peer_rate = median(&peer_rates);
    let mut sides = serde_json::Map::new();
    let mut ratios = serde_json::Map::new();
    for (kernels, rates) in &host {
        let rate = median(rates);
        sides.insert(
            kernels.clone(),
            serde_json::json!({"episodes": rust_episodes, "episodes_per_minute": rate, "rounds": rates}),
        );
        ratios.insert(kernels.clone(), serde_json::json!(rate / peer_rate));
    }
    let result = serde_json::json!({
        "what": "the equal-work race: the fixture's random-weight LeRobot ACT (lerobot 0.6.1 save_pretrained), imported by \
                 import-lerobot for host-harness and exported back for LeRobot. Success is 0 on both sides: a speed comparison only.",
        "goal": "host-harness eval >= 3x the equal-work Python loop's episodes per minute",
        "settings": {
            "task": "transfer cube, scripted initial poses (host-harness sim_transfer_cube_scripted, gym-aloha AlohaTransferCube-v0)",
            "episode_steps": 400,
            "image": [480, 640],
            "threads": EQUAL_THREADS,
            "mujoco_gl": "egl (Mesa, CPU)",
            "execution": "100 actions per chunk: LeRobot's n_action_steps = 100, host-harness's fixed_k100",
            "seeds_from": RACE_SEED,
            "work": "the same on both sides: 400 control steps of MuJoCo 3.17 physics (10 substeps each) with the task's reward, \
                     4 ACT queries, 4 renders of the top camera at 480x640 with the scene's shadows and 4x MSAA",
            "python_loop": "LeRobot's ACTPolicy.select_action with its pre- and postprocessors (as eval_policy's rollout applies them), \
                            gym-aloha's task and physics stepped as control.Environment.step does, without the observation \
                            (checked bit-identical to env.step over 10 steps); the top camera rendered only when the action queue is empty",
            "timing": "host-harness: the whole command (process start, ACT load and, for openvino, its export, compile and check included); \
                       Python: policy and env setup plus the loop (interpreter start and imports excluded); median over rounds",
            "rounds": rounds,
        },
        "host_harness": sides,
        "python_equal_loop": {"episodes": peer_episodes, "episodes_per_minute": peer_rate, "rounds": peer_rates, "detail": peer_details},
        "ratio": ratios,
    });
    let summary = serde_json::json!({
        "settings": result["settings"],
        "host_harness_episodes_per_minute": result["host_harness"],
        "python_equal_loop_episodes_per_minute": peer_rate,
        "ratio": result["ratio"],
        "goal": result["goal"],
        "detail": "results/bench/lerobot_equal.json",
    });
    let detail = out.write(EQUAL_KEY, &result, summary)?;
    let summary: Vec<String> = host
        .iter()
        .map(|(k, rates)| format!("host-harness ({k}) {:.2} ({:.2}x)", median(rates), median(rates) / peer_rate))
        .collect();
    println!(
        "bench-peers: equal work, episodes per minute: {}, Python loop {peer_rate:.2} (goal >= 3x); wrote {}",
        summary.join(", "),
        detail.display()
    );
    Ok(())
}
