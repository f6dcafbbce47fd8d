//! The command line refuses bad input before any work, and never replaces
//! or mislabels results (issue 22). Each test gives an input and the
//! refusal it must meet, and checks that nothing was written.

use std::path::{Path, PathBuf};

use clap::Parser;
use host_harness::act::config::Preset;
use host_harness::act::fingerprint;
use host_harness::act::kernels::ActKernels;
use host_harness::act::policy::{ActPolicy, CheckpointConfig, Normalization};
use host_harness::commands::eval::EvalArgs;
use host_harness::eval::run::EvalPlan;
use selector_core::testkit::{encode, features, random_params, Rng};
use selector_core::{Kind, PAPER_CANDIDATES};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    eval: EvalArgs,
}

/// A scratch folder with an untrained smoke-preset ACT for `task_of_act`.
struct Scratch {
    dir: PathBuf,
    act: PathBuf,
    features: usize,
}

impl Scratch {
    fn new(name: &str, task_of_act: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("cli-safety-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        tch::manual_seed(3);
        let preset = Preset::load("smoke").unwrap();
        let policy = ActPolicy::new(&preset.model, Normalization::identity(), tch::Device::Cpu).unwrap();
        let mut config = CheckpointConfig::new(preset.model.clone(), Normalization::identity());
        config.task = task_of_act.to_string();
        let act = dir.join("act");
        policy.save(&act, &config).unwrap();
        let features = policy.config().feature_dim() as usize;
        Self { dir, act, features }
    }

    /// A selector image of `kind` with `candidates` for chunks of `chunk_len`.
    fn image(&self, name: &str, kind: Kind, candidates: &[u16], chunk_len: u16) -> PathBuf {
        let mut rng = Rng(7);
        let params = random_params(&mut rng, self.features, 16, candidates, chunk_len);
        let image = encode(&params, kind, &features(&mut rng, &params, 8));
        let path = self.dir.join(name);
        image.write(&path).unwrap();
        path
    }

    fn args(&self, extra: &[&str]) -> EvalArgs {
        let mut argv = vec![
            "eval".to_string(),
            "--task=sim_transfer_cube_scripted".into(),
            format!("--act={}", self.act.display()),
            format!("--out={}", self.out().display()),
        ];
        if !extra.iter().any(|e| e.starts_with("--episodes")) {
            argv.push("--episodes=2".into());
        }
        argv.extend(extra.iter().map(|s| s.to_string()));
        Cli::try_parse_from(argv).unwrap().eval
    }

    fn out(&self) -> PathBuf {
        self.dir.join("eval.json")
    }

    /// The evaluation `extra` asks for, prepared (ACT on the default kernels).
    fn plan(&self, extra: &[&str]) -> anyhow::Result<EvalPlan> {
        self.args(extra).request(ActKernels::DEFAULT).and_then(EvalPlan::prepare)
    }

    /// The error `prepare` gives for `extra`; nothing may have been written.
    fn refusal(&self, extra: &[&str]) -> String {
        let err = match self.plan(extra) {
            Ok(_) => panic!("{extra:?} was accepted"),
            Err(e) => format!("{e:#}"),
        };
        assert!(!self.out().exists(), "{extra:?}: a refused run wrote {}", self.out().display());
        err
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn assert_contains(err: &str, want: &str) {
    assert!(err.contains(want), "expected {want:?} in: {err}");
}

#[test]
fn every_policy_is_checked_before_the_first_episode() {
    let s = Scratch::new("policies", "sim_transfer_cube_scripted");
    let f32_image = s.image("a.f32.ksel", Kind::F32, &PAPER_CANDIDATES, 100);
    let good = format!("adaptive_f32={}", f32_image.display());
    // A typo in the third policy, a missing image in the third.
    assert_contains(&s.refusal(&[&format!("--policies=fixed_k100,{good},fixd_k50")]), "unknown policy \"fixd_k50\"");
    let missing = s.dir.join("missing.ksel");
    let err = s.refusal(&[&format!("--policies=fixed_k100,{good},adaptive_q8={}", missing.display())]);
    assert_contains(&err, "missing.ksel");
    assert_contains(&err, "adaptive_q8");
    assert_contains(&s.refusal(&["--policies=fixed_k100,fixed_k100"]), "given twice");
    assert_contains(&s.refusal(&["--policies="]), "empty entry");
    assert_contains(&s.refusal(&["--policies=fixed_k101"]), "longer than ACT's chunk");
    // The good list is accepted.
    s.plan(&[&format!("--policies=fixed_k100,{good}")]).unwrap();
}

#[test]
fn images_must_match_their_label_and_the_chunk() {
    let s = Scratch::new("images", "sim_transfer_cube_scripted");
    let q8 = s.image("a.q8.ksel", Kind::Q8, &PAPER_CANDIDATES, 100);
    let err = s.refusal(&[&format!("--policies=adaptive_f32={}", q8.display())]);
    assert_contains(&err, "is a q8 selector image but policy adaptive_f32 runs f32 images: name it adaptive_q8");
    let long = s.image("k200.ksel", Kind::F32, &[1, 50, 150], 200);
    let err = s.refusal(&[&format!("--policies=adaptive_f32={}", long.display())]);
    assert_contains(&err, "k' = 150 is longer than ACT's chunk (100 actions)");
    let mut rng = Rng(8);
    let mut params = random_params(&mut rng, s.features, 16, &PAPER_CANDIDATES, 100);
    params.profile.execution = selector_core::Execution::Ensembled;
    let te = s.dir.join("te.ksel");
    encode(&params, Kind::F32, &features(&mut rng, &params, 8)).write(&te).unwrap();
    let err = s.refusal(&[&format!("--policies=adaptive_f32={}", te.display())]);
    assert_contains(
        &err,
        "was trained for Ensembled execution but policy adaptive_f32 runs Plain: name it adaptive_te",
    );
    s.plan(&[&format!("--policies=adaptive_te={}", te.display())]).unwrap();
    let flash = s.image("a.bin", Kind::F32, &PAPER_CANDIDATES, 100);
    assert_contains(&s.refusal(&[&format!("--policies=adaptive_f32={}", flash.display())]), "is a flash binary");
    // Wider than the firmware runs: refused before the run, with the limit
    // the episodes would decode it with (one set of limits).
    let wide = s.dir.join("wide.ksel");
    let hidden = selector_core::limits::FIRMWARE_MAX_HIDDEN + 1;
    let params = random_params(&mut rng, s.features, hidden, &PAPER_CANDIDATES, 100);
    encode(&params, Kind::F32, &features(&mut rng, &params, 8)).write(&wide).unwrap();
    let err = s.refusal(&[&format!("--policies=adaptive_f32={}", wide.display())]);
    assert_contains(&err, "not a valid selector image for policy adaptive_f32");
    assert_contains(
        &err,
        &format!("at most {} inputs and {} hidden units", selector_core::limits::FIRMWARE_MAX_INPUT, hidden - 1),
    );
}

#[test]
fn flash_binaries_are_checked_before_qemu_starts() {
    let s = Scratch::new("flash", "sim_transfer_cube_scripted");
    // A selector image passed where a flash binary goes.
    let image = s.image("selector.bin", Kind::F32, &PAPER_CANDIDATES, 100);
    let err = s.refusal(&[&format!("--policies=adaptive_mcu={}", image.display())]);
    assert_contains(&err, "is not a flash binary with a selector");
    // A truncated flash binary: the firmware region, then half an image.
    let slot = host_harness::hil::flash::IMAGE_SLOT_OFFSET;
    let mut bytes = vec![0u8; slot];
    bytes[..8].copy_from_slice(&[0x00, 0x00, 0x01, 0x20, 0x41, 0x01, 0x00, 0x00]);
    let ksel = std::fs::read(s.image("whole.ksel", Kind::F32, &PAPER_CANDIDATES, 100)).unwrap();
    bytes.extend_from_slice(&ksel[..ksel.len() / 2]);
    let truncated = s.dir.join("truncated.bin");
    std::fs::write(&truncated, &bytes).unwrap();
    let err = s.refusal(&[&format!("--policies=adaptive_mcu={}", truncated.display())]);
    assert_contains(&err, "selector slot");
}

#[test]
fn an_act_of_another_task_is_refused_unless_asked_for() {
    let s = Scratch::new("task", "sim_insertion_scripted");
    let err = s.refusal(&["--policies=fixed_k100"]);
    assert_contains(&err, "trained for sim_insertion_scripted, not sim_transfer_cube_scripted");
    assert_contains(&err, "--allow-task-mismatch");
    s.plan(&["--policies=fixed_k100", "--allow-task-mismatch"]).unwrap();
}

#[test]
fn seeds_and_numbers_are_checked_at_parse_time() {
    let s = Scratch::new("seeds", "sim_transfer_cube_scripted");
    assert_contains(&s.refusal(&["--seed-start=18446744073709551615"]), "past the largest seed");
    assert_contains(&s.refusal(&["--seed-start=40"]), "demonstration seed");
    assert_contains(&s.refusal(&["--episodes=0"]), "at least 1");
    assert_contains(&s.refusal(&["--episodes=18446744073709551615"]), "more than the 1000000");
    let nan = Cli::try_parse_from(["eval", "--task=sim_transfer_cube_scripted", "--ensemble-m=nan"]);
    assert!(nan.err().is_some_and(|e| e.to_string().contains("not a finite number")));
}

#[test]
fn an_unwritable_output_is_found_before_any_episode() {
    let s = Scratch::new("unwritable", "sim_transfer_cube_scripted");
    let blocker = s.dir.join("a-file");
    std::fs::write(&blocker, b"").unwrap();
    let out = blocker.join("eval.json");
    let args = Cli::try_parse_from([
        "eval".to_string(),
        "--task=sim_transfer_cube_scripted".into(),
        format!("--act={}", s.act.display()),
        "--policies=fixed_k100".into(),
        format!("--out={}", out.display()),
    ])
    .unwrap()
    .eval;
    let err = format!("{:#}", EvalPlan::prepare(args.request(ActKernels::DEFAULT).unwrap()).err().expect("refused"));
    assert_contains(&err, "is a file, not a folder");
}

#[test]
fn the_default_output_is_outside_the_committed_results() {
    let args = Cli::try_parse_from(["eval", "--task=sim_transfer_cube_human", "--act=x"]).unwrap().eval;
    let request = args.request(ActKernels::DEFAULT).unwrap();
    assert_eq!(request.out, Path::new("target/eval/sim_transfer_cube_human/eval.json"));
}

#[test]
fn render_and_replay_refuse_outputs_of_another_kind() {
    use host_harness::sim::env::RenderSettings;
    use host_harness::sim::snapshot::{check_png_path, render_task};
    use host_harness::sim::task::Task;
    assert_contains(&check_png_path(Path::new("x.json")).unwrap_err().to_string(), "must be a .png file");
    let err = render_task(Task::TransferCube, 0, "nope", RenderSettings::plain(48, 64), Path::new("x.png"));
    assert_contains(&err.unwrap_err().to_string(), "--camera \"nope\"");
    let err = host_harness::dataset::ReplayTarget::of(Path::new("one.png")).unwrap_err().to_string();
    assert_contains(&err, "cannot hold an episode's frames");
}

#[test]
fn record_refuses_a_folder_that_holds_episodes_unless_resumed() {
    use host_harness::commands::sim::{record_episodes, RecordArgs, ScriptedEvalArgs};
    #[derive(Parser)]
    struct Record {
        #[command(flatten)]
        args: RecordArgs,
    }
    #[derive(Parser)]
    struct Scripted {
        #[command(flatten)]
        args: ScriptedEvalArgs,
    }
    let s = Scratch::new("record", "sim_transfer_cube_scripted");
    let data = s.dir.join("data");
    let argv = |episodes: &str, extra: &[&str]| {
        let mut v = vec![
            "record".to_string(),
            "--task=sim_transfer_cube_scripted".into(),
            format!("--episodes={episodes}"),
            format!("--out={}", data.display()),
            "--height=48".into(),
            "--width=64".into(),
        ];
        v.extend(extra.iter().map(|e| e.to_string()));
        Record::try_parse_from(v)
    };
    let e = argv("0", &[]).err().expect("--episodes 0 must be refused").to_string();
    assert!(e.contains("invalid value '0' for '--episodes"), "--episodes 0 is refused at parse time: {e}");
    let defaults = Record::try_parse_from(["record", "--task=sim_transfer_cube_scripted", "--episodes=1", "--out=x"]);
    let defaults = defaults.unwrap().args;
    assert_eq!((defaults.height, defaults.width, defaults.uncompressed), (120, 160, false), "the shipped recipe");
    record_episodes(&argv("1", &[]).unwrap().args).unwrap();
    let first = std::fs::read(data.join("episode_0.hdf5")).unwrap();
    let err = format!("{:#}", record_episodes(&argv("2", &[]).unwrap().args).unwrap_err());
    assert_contains(&err, "already holds 1 episodes");
    assert_contains(&err, "--resume");
    assert_eq!(std::fs::read(data.join("episode_0.hdf5")).unwrap(), first, "the refused run left the episode alone");
    record_episodes(&argv("2", &["--resume"]).unwrap().args).unwrap();
    let seeds: Vec<u64> = (0..2)
        .map(|i| {
            let e = host_harness::dataset::read_episode(&data.join(format!("episode_{i}.hdf5")), None).unwrap();
            e.metadata.unwrap().seed
        })
        .collect();
    assert!(seeds[1] > seeds[0], "the resumed episode continues after the last seed: {seeds:?}");
    let e = Scripted::try_parse_from(["scripted-eval", "--task=sim_transfer_cube_scripted", "--episodes=0"])
        .err()
        .expect("--episodes 0 must be refused");
    assert!(e.to_string().contains("invalid value '0' for '--episodes"), "{e}");
}

/// Writes `out` holding policy `name` with one episode, recorded under
/// `numerics` and this ACT's hash, as a run on another machine would.
fn write_recorded(s: &Scratch, out: &Path, name: &str, numerics: host_harness::numerics::Fingerprint) {
    use host_harness::eval::schema::{EpisodeRecord, EvalDoc, PolicyIdentity};
    let mut doc = EvalDoc::new("sim_transfer_cube_scripted", 100_000);
    let episode = EpisodeRecord {
        seed: 100_000,
        max_reward: 4,
        success: true,
        held_success: true,
        queries: 4,
        steps: 400,
        steps_to_success: Some(300),
        ks: vec![100; 4],
        decision_stages: vec![0; 4],
        targets_hash: 1,
        act_samples: None,
        starved_steps: 0,
        late_choices: 0,
    };
    let act_sha = host_harness::weights::sha256_file(&s.act.join(host_harness::act::policy::WEIGHTS_FILE)).unwrap();
    let hashes = PolicyIdentity { act: Some(act_sha), ..Default::default() };
    doc.set_policy(name, vec![episode], hashes, Some(numerics));
    std::fs::write(out, doc.to_text().unwrap()).unwrap();
}

#[test]
fn episodes_under_other_numerics_are_not_paired_unless_asked_for() {
    use host_harness::eval::schema::EvalDoc;

    let s = Scratch::new("numerics", "sim_transfer_cube_scripted");
    let mut elsewhere = fingerprint::of(ActKernels::DEFAULT);
    elsewhere.probe = "0000000000000000".into();
    elsewhere.threads += 1;
    write_recorded(&s, &s.out(), "fixed_k100", elsewhere.clone());
    let before = std::fs::read(s.out()).unwrap();
    let prepare = |extra: &[&str]| s.plan(extra).map(|_| ()).map_err(|e| format!("{e:#}"));
    // --resume onto episodes of other numerics: refused, even with the flag.
    let err = prepare(&["--policies=fixed_k100", "--resume"]).unwrap_err();
    assert_contains(&err, "recorded under other numerics");
    assert_contains(&err, "probe: 0000000000000000 vs");
    assert_contains(&err, "threads:");
    let err = prepare(&["--policies=fixed_k100", "--resume", "--allow-mixed-numerics"]).unwrap_err();
    assert_contains(&err, "recorded under other numerics");
    // A new policy beside them: refused unless the pairing is on purpose.
    let err = prepare(&["--policies=fixed_k30"]).unwrap_err();
    assert_contains(&err, "holds policies recorded under other numerics");
    assert_contains(&err, "--allow-mixed-numerics");
    assert_eq!(std::fs::read(s.out()).unwrap(), before, "a refused run changed the file");
    prepare(&["--policies=fixed_k30", "--allow-mixed-numerics"]).unwrap();
    // Replacing the only policy leaves nothing to pair with.
    prepare(&["--policies=fixed_k100", "--replace"]).unwrap();

    // merge: shards of one policy under two numerics.
    let (a, b) = (s.dir.join("eval.shard-0-of-2.json"), s.dir.join("eval.shard-1-of-2.json"));
    for (path, index, numerics) in [(&a, 0, fingerprint::of(ActKernels::DEFAULT)), (&b, 1, elsewhere)] {
        write_recorded(&s, path, "fixed_k100", numerics);
        let mut doc = EvalDoc::load(path).unwrap();
        doc.shard = Some(host_harness::eval::schema::ShardInfo { index, count: 2, episodes: 2 });
        let mut p = doc.policies.remove("fixed_k100").unwrap();
        p.per_episode[0].seed = 100_000 + index as u64;
        let (numerics, hashes) = (p.numerics.clone(), host_harness::eval::schema::PolicyIdentity::of("fixed_k100", &p));
        doc.set_policy("fixed_k100", p.per_episode, hashes, numerics);
        std::fs::write(path, doc.to_text().unwrap()).unwrap();
    }
    let merged = s.dir.join("merged.json");
    let merge = |allow| {
        host_harness::eval::shard::merge_shards(
            &[a.clone(), b.clone()],
            &merged,
            host_harness::eval::shard::MergeAllows { mixed_numerics: allow, ..Default::default() },
        )
    };
    assert_contains(&format!("{:#}", merge(false).unwrap_err()), "ran under other numerics");
    assert!(!merged.exists(), "a refused merge wrote its output");
    assert!(merge(true).unwrap().mixed_numerics);

    // table: rows under two fingerprints are refused unless asked for; the
    // file marked mixed says so.
    let results = s.dir.join("results");
    for (task, file) in [("sim_transfer_cube_scripted", &s.out()), ("sim_insertion_scripted", &merged)] {
        std::fs::create_dir_all(results.join(task)).unwrap();
        // Each file under its own task's folder (a file's place must name its task).
        let mut doc: serde_json::Value = serde_json::from_slice(&std::fs::read(file).unwrap()).unwrap();
        doc["task"] = task.into();
        std::fs::write(results.join(task).join("eval.json"), doc.to_string()).unwrap();
    }
    let files = host_harness::commands::eval::eval_files(&results).unwrap();
    let err = format!("{:#}", host_harness::eval::table::markdown(&files, false).unwrap_err());
    assert_contains(&err, "numerics fingerprints, so they are not paired runs");
    let table = host_harness::eval::table::markdown(&files, true).unwrap();
    assert_contains(&table, "These rows ran under 2 numerics fingerprints");
    assert_contains(&table, "on purpose (`--allow-mixed-numerics`)");
}

/// Runs the host-harness binary from the repository root (the shipped
/// weights are the defaults); returns (success, stderr).
fn harness(args: &[&str]) -> (bool, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_host-harness"))
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join(".."))
        .args(args)
        .output()
        .unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stderr).to_string())
}

/// Every file under `dir` with its bytes, sorted: what must not change.
fn tree(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut files = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                todo.push(path.clone());
                files.push((path, Vec::new()));
            } else {
                files.push((path.clone(), std::fs::read(&path).unwrap()));
            }
        }
    }
    files.sort();
    files
}

#[test]
fn trainers_never_replace_what_they_do_not_own() {
    let dir = std::env::temp_dir().join(format!("cli-safety-trainers-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mine = dir.join("mine");
    std::fs::create_dir_all(mine.join("best")).unwrap();
    std::fs::write(mine.join("notes.txt"), b"a user's notes").unwrap();
    std::fs::write(dir.join("file.txt"), b"a user's file").unwrap();
    let before = tree(&dir);
    let (mine_s, file_s, data_s) = (
        mine.display().to_string(),
        dir.join("file.txt").display().to_string(),
        dir.join("no-data").display().to_string(),
    );
    let task = "sim_transfer_cube_scripted";
    for (args, want) in [
        (vec!["train-selector", "--task", task, "--preset", "smoke", "--out", &mine_s], "already holds 2 entries"),
        (
            vec!["train-selector", "--task", task, "--preset", "smoke", "--out", &file_s],
            "is a file, but a folder is written there",
        ),
        (
            vec!["train-act", "--task", task, "--preset", "smoke", "--data", &data_s, "--out", &mine_s],
            "already holds 2 entries",
        ),
        (
            vec!["train-act", "--task", task, "--preset", "smoke", "--data", &data_s, "--out", &file_s],
            "is a file, but a folder is written there",
        ),
    ] {
        let (ok, err) = harness(&args);
        assert!(!ok && err.contains(want), "{args:?}: expected {want:?} in: {err}");
        assert_eq!(tree(&dir), before, "{args:?} changed the user's files");
    }

    // A selector run of another task, or of another width: refused before
    // any tensor loads (no libtorch error).
    use host_harness::selector::checkpoint::{SelectorCheckpoint, STATE};
    use host_harness::selector::train::SelectorTrainConfig;
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    let mut config = SelectorTrainConfig::new(768, 2, 2);
    config.selector.hidden_dim = 32;
    let mut state = SelectorCheckpoint {
        config,
        task: "sim_insertion_scripted".into(),
        act: PathBuf::from("weights/act/sim_insertion_scripted"),
        iteration: 1,
        log: Vec::new(),
        act_sha256: None,
        numerics: None,
        query_cost: None,
    };
    std::fs::write(run.join(STATE), serde_json::to_string(&state).unwrap()).unwrap();
    let run_s = run.display().to_string();
    let (ok, err) = harness(&["train-selector", "--task", task, "--preset", "smoke", "--resume", "--out", &run_s]);
    assert!(
        !ok && err.contains("trains a selector for task sim_insertion_scripted, not sim_transfer_cube_scripted"),
        "{err}"
    );
    state.task = task.into();
    std::fs::write(run.join(STATE), serde_json::to_string(&state).unwrap()).unwrap();
    let (ok, err) = harness(&[
        "train-selector",
        "--task",
        task,
        "--preset",
        "smoke",
        "--resume",
        "--hidden",
        "64",
        "--out",
        &run_s,
    ]);
    assert!(
        !ok && err.contains("has another configuration") && err.contains("hidden width is 32, asked for 64"),
        "{err}"
    );
    assert!(!err.contains("libtorch") && !err.contains("panicked"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_second_writer_of_one_eval_file_is_refused_naming_the_first() {
    let s = Scratch::new("two-writers", "sim_transfer_cube_scripted");
    let first = s.plan(&["--policies=fixed_k100"]).unwrap();
    let err = format!("{:#}", s.plan(&["--policies=fixed_k30"]).err().unwrap());
    assert_contains(&err, "is being written by another command");
    assert_contains(&err, &format!("process {}", std::process::id()));
    drop(first);
    // Done: the next writer goes ahead, and no lock file stays behind.
    drop(s.plan(&["--policies=fixed_k30"]).unwrap());
    assert!(!s.dir.join(".eval.json.lock").exists());
}

/// The ensembling decay m changes every ensembled episode, so it is recorded
/// with the policy: resume refuses another m, and a file from before m was
/// recorded is read as ACT's m for the rules (no other value reached them)
/// and as unknown for temporal ensembling.
#[test]
fn resume_and_merge_refuse_another_ensembling_decay() {
    use host_harness::eval::schema::{EvalDoc, PolicyIdentity};

    let s = Scratch::new("ensemble-m", "sim_transfer_cube_scripted");
    let prepare = |extra: &[&str]| s.plan(extra).map(|_| ()).map_err(|e| format!("{e:#}"));
    for name in ["fixed_k10_te", "temporal_ensemble"] {
        write_recorded(&s, &s.out(), name, fingerprint::of(ActKernels::DEFAULT));
        let mut doc = EvalDoc::load(&s.out()).unwrap();
        let p = doc.policies.remove(name).unwrap();
        let identity = PolicyIdentity { ensemble_m: Some(0.01), ..PolicyIdentity::of(name, &p) };
        doc.set_policy(name, p.per_episode, identity, p.numerics);
        std::fs::write(&s.out(), doc.to_text().unwrap()).unwrap();
        assert!(std::fs::read_to_string(s.out()).unwrap().contains("\"ensemble_m\": 0.01"), "m is written");
        let before = std::fs::read(s.out()).unwrap();
        let policies = format!("--policies={name}");
        let err = prepare(&[&policies, "--resume", "--ensemble-m=0.9"]).unwrap_err();
        assert_contains(&err, "ensembling decay m = 0.01");
        assert_contains(&err, "--ensemble-m 0.01");
        prepare(&[&policies, "--resume"]).unwrap();
        prepare(&[&policies, "--resume", "--ensemble-m=0.01"]).unwrap();
        assert_eq!(std::fs::read(s.out()).unwrap(), before, "a refused run changed the file");
        std::fs::remove_file(s.out()).unwrap();
    }
    // Files from before m was recorded.
    let summary = |name: &str| {
        write_recorded(&s, &s.out(), name, fingerprint::of(ActKernels::DEFAULT));
        EvalDoc::load(&s.out()).unwrap().policies.remove(name).unwrap()
    };
    let old_rule = summary("fixed_k10_te");
    assert_eq!(old_rule.ensemble_m, None);
    assert_eq!(PolicyIdentity::of("fixed_k10_te", &old_rule).ensemble_m, Some(0.01));
    prepare(&["--policies=fixed_k10_te", "--resume"]).unwrap();
    let old_te = summary("temporal_ensemble");
    assert_eq!(PolicyIdentity::of("temporal_ensemble", &old_te).ensemble_m, None, "TE's m is unknown");
    let err = prepare(&["--policies=temporal_ensemble", "--resume"]).unwrap_err();
    assert_contains(&err, "unrecorded");
    assert_eq!(PolicyIdentity::of("fixed_k100", &summary("fixed_k100")).ensemble_m, None, "plain: no m");

    // merge: two shards of one policy under two m.
    let (a, b) = (s.dir.join("eval.shard-0-of-2.json"), s.dir.join("eval.shard-1-of-2.json"));
    for (path, index, m) in [(&a, 0, 0.01f64), (&b, 1, 0.9)] {
        write_recorded(&s, path, "fixed_k10_te", fingerprint::of(ActKernels::DEFAULT));
        let mut doc = EvalDoc::load(path).unwrap();
        doc.shard = Some(host_harness::eval::schema::ShardInfo { index, count: 2, episodes: 2 });
        let mut p = doc.policies.remove("fixed_k10_te").unwrap();
        p.per_episode[0].seed = 100_000 + index as u64;
        let identity = PolicyIdentity { ensemble_m: Some(m), ..PolicyIdentity::of("fixed_k10_te", &p) };
        doc.set_policy("fixed_k10_te", p.per_episode, identity, p.numerics);
        std::fs::write(path, doc.to_text().unwrap()).unwrap();
    }
    let merged = s.dir.join("merged.json");
    let err = host_harness::eval::shard::merge_shards(&[a, b], &merged, Default::default()).unwrap_err();
    assert_contains(&format!("{err:#}"), "ensembling decay m");
    assert!(!merged.exists(), "a refused merge wrote its output");
}

/// Portable numerics pair across CPUs, so shards from two machines merge;
/// the merged row names every CPU its episodes ran on, not the first only.
#[test]
fn a_merged_row_names_every_cpu_its_shards_ran_on() {
    use host_harness::eval::schema::{EvalDoc, PolicyIdentity, ShardInfo};

    let s = Scratch::new("shard-cpus", "sim_transfer_cube_scripted");
    let mut here = fingerprint::of(ActKernels::DEFAULT);
    here.mode = host_harness::numerics::Mode::Portable;
    let mut there = here.clone();
    there.cpu.model = "Another CPU".into();
    there.cpu.flags.retain(|f| f != "avx512f");
    let shard = |name: &str, index: usize, numerics: host_harness::numerics::Fingerprint| {
        let path = s.dir.join(format!("{name}.shard-{index}-of-2.json"));
        write_recorded(&s, &path, "fixed_k100", numerics);
        let mut doc = EvalDoc::load(&path).unwrap();
        doc.shard = Some(ShardInfo { index, count: 2, episodes: 2 });
        let mut p = doc.policies.remove("fixed_k100").unwrap();
        p.per_episode[0].seed = 100_000 + index as u64;
        let hashes = PolicyIdentity::of("fixed_k100", &p);
        doc.set_policy("fixed_k100", p.per_episode, hashes, p.numerics);
        std::fs::write(&path, doc.to_text().unwrap()).unwrap();
        path
    };
    let merge = |shards: [std::path::PathBuf; 2], out: &str| {
        let out = s.dir.join(out);
        host_harness::eval::shard::merge_shards(&shards, &out, Default::default()).unwrap();
        EvalDoc::load(&out).unwrap().policies.remove("fixed_k100").unwrap()
    };
    let two = merge([shard("two", 0, here.clone()), shard("two", 1, there.clone())], "two.json");
    assert_eq!(two.shard_cpus, vec![here.cpu.clone(), there.cpu], "both machines are named");
    assert_eq!(two.numerics.unwrap().cpu, here.cpu);
    let one = merge([shard("one", 0, here.clone()), shard("one", 1, here)], "one.json");
    assert!(one.shard_cpus.is_empty(), "one CPU is the row's own numerics");
}

/// `--act` one level off a checkpoint says what to pass instead.
#[test]
fn act_folders_one_level_off_say_what_to_pass() {
    use host_harness::act::policy::{CONFIG_FILE, WEIGHTS_FILE};
    let s = Scratch::new("act-folders", "sim_transfer_cube_scripted");
    let run = s.dir.join("act-run");
    std::fs::create_dir_all(run.join("best")).unwrap();
    for f in [CONFIG_FILE, WEIGHTS_FILE] {
        std::fs::copy(s.act.join(f), run.join("best").join(f)).unwrap();
    }
    let eval = |act: &Path| {
        let args = Cli::try_parse_from([
            "eval".to_string(),
            "--task=sim_transfer_cube_scripted".into(),
            format!("--act={}", act.display()),
            "--policies=fixed_k100".into(),
            format!("--out={}", s.out().display()),
        ])
        .unwrap()
        .eval;
        format!("{:#}", args.request(ActKernels::DEFAULT).and_then(EvalPlan::prepare).map(|_| ()).unwrap_err())
    };
    let err = eval(&run);
    assert_contains(&err, "is a train-act run folder");
    assert_contains(&err, &run.join("best").display().to_string());
    let selector_run = s.dir.join("selector-run");
    std::fs::create_dir_all(&selector_run).unwrap();
    std::fs::write(selector_run.join("selector.json"), b"{}").unwrap();
    assert_contains(&eval(&selector_run), "is a selector run");
    let empty = s.dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert_contains(&eval(&empty), "is not an ACT checkpoint: it has no config.json and model.safetensors");
    assert!(!s.out().exists());
}

#[test]
fn the_doors_refuse_each_class_with_what_to_do() {
    use host_harness::eval::schema::EvalDoc;
    let s = Scratch::new("doors", "sim_transfer_cube_scripted");

    // A row of another ACT: refused unless on purpose, and then marked.
    write_recorded(&s, &s.out(), "fixed_k100", fingerprint::of(ActKernels::DEFAULT));
    let mut doc: serde_json::Value = serde_json::from_slice(&std::fs::read(s.out()).unwrap()).unwrap();
    doc["policies"]["fixed_k100"]["act_sha256"] = "ab".repeat(32).into();
    std::fs::write(s.out(), doc.to_string()).unwrap();
    let before = std::fs::read(s.out()).unwrap();
    let prepare = |extra: &[&str]| s.plan(extra).map_err(|e| format!("{e:#}"));
    let err = prepare(&["--policies=fixed_k30"]).err().unwrap();
    assert_contains(&err, "holds policies of another ACT");
    assert_contains(&err, "--allow-mixed-acts");
    assert!(prepare(&["--policies=fixed_k30", "--allow-mixed-acts"]).is_ok());
    assert_eq!(std::fs::read(s.out()).unwrap(), before, "a prepared run wrote nothing");
    // A file that mixes ACTs without the mark is refused on read.
    let mut mixed = EvalDoc::load(&s.out()).unwrap();
    let mut other = mixed.policies["fixed_k100"].clone();
    other.act_sha256 = Some("cd".repeat(32));
    mixed.policies.insert("fixed_k30".into(), other);
    std::fs::write(s.out(), mixed.to_text().unwrap()).unwrap();
    assert_contains(&format!("{:#}", EvalDoc::load(&s.out()).unwrap_err()), "is not marked `mixed_acts`");

    // A repeated key: refused, not last-one-wins.
    let text = std::fs::read_to_string(s.out()).unwrap();
    let twice = text.replacen("\"policies\": {", "\"policies\": {\n\"fixed_k30\": {},", 1);
    std::fs::write(s.out(), twice).unwrap();
    assert_contains(&format!("{:#}", EvalDoc::load(&s.out()).unwrap_err()), "key `fixed_k30` appears twice");

    // Not an eval file at all.
    std::fs::write(s.out(), b"my notes").unwrap();
    assert_contains(&s.plan(&[]).err().map(|e| format!("{e:#}")).unwrap(), "is not an eval file");
    assert_eq!(std::fs::read(s.out()).unwrap(), b"my notes");
    std::fs::remove_file(s.out()).unwrap();

    // A user's file where the lock goes is neither taken nor removed.
    let lock = s.dir.join(".eval.json.lock");
    std::fs::write(&lock, b"mine").unwrap();
    assert_contains(&s.refusal(&[]), "is not a lock this project wrote");
    assert_eq!(std::fs::read(&lock).unwrap(), b"mine");
    std::fs::remove_file(&lock).unwrap();

    // A link is never written through; a trailing slash names a folder.
    let target = s.dir.join("real.json");
    std::fs::write(&target, b"{}").unwrap();
    let link = s.dir.join("link.json");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let eval = |out: String| {
        let argv =
            ["eval".into(), "--task=sim_transfer_cube_scripted".into(), format!("--act={}", s.act.display()), out];
        let args = Cli::try_parse_from(argv).unwrap().eval;
        format!("{:#}", args.request(ActKernels::DEFAULT).and_then(EvalPlan::prepare).err().expect("refused"))
    };
    assert_contains(&eval(format!("--out={}", link.display())), "is a symbolic link");
    assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
    assert_contains(&eval(format!("--out={}/new/", s.dir.display())), "ends in '/'");
    assert!(!s.dir.join("new").exists());

    // --act naming the weights file, and a config that would allocate without bound.
    let weights = s.act.join(host_harness::act::policy::WEIGHTS_FILE);
    let task = "sim_transfer_cube_scripted".parse().unwrap();
    let err = format!("{:#}", host_harness::weights::load_act(&weights, task, false).err().unwrap());
    assert_contains(&err, "is a file; --act takes the checkpoint folder");
    let config = s.act.join(host_harness::act::policy::CONFIG_FILE);
    let good = std::fs::read_to_string(&config).unwrap();
    for (field, value) in [("chunk_size", "100000000000"), ("d_model", "-2"), ("n_encoder_layers", "100000")] {
        let mut json: serde_json::Value = serde_json::from_str(&good).unwrap();
        json["model"][field] = serde_json::from_str(value).unwrap();
        std::fs::write(&config, json.to_string()).unwrap();
        let err = format!("{:#}", host_harness::weights::load_act(&s.act, task, false).err().unwrap());
        assert_contains(&err, &format!("`{field}` = {value} is outside"));
        assert_contains(&err, "config.json");
    }
    let mut json: serde_json::Value = serde_json::from_str(&good).unwrap();
    (json["model"]["d_model"], json["model"]["dim_feedforward"]) = (8192.into(), 65536.into());
    std::fs::write(&config, json.to_string()).unwrap();
    let err = format!("{:#}", host_harness::weights::load_act(&s.act, task, false).err().unwrap());
    assert_contains(&err, "GB of f32 weights, over the 8 GB");
}

#[test]
fn a_latency_is_recorded_per_row_and_one_file_holds_one() {
    use host_harness::eval::schema::EvalDoc;
    let s = Scratch::new("latency", "sim_transfer_cube_scripted");
    let run = |extra: &[&str]| s.plan(extra).and_then(|p| p.run());
    run(&["--policies=fixed_k30", "--latency-steps=3", "--episodes=1"]).unwrap();
    let doc = EvalDoc::load(&s.out()).unwrap();
    let row = &doc.policies["fixed_k30"];
    assert_eq!(row.latency_steps, 3);
    assert_eq!(row.per_episode[0].starved_steps, 3, "the first chunk is waited for");
    assert_eq!(row.mean_starved_steps, Some(3.0));
    let err = format!("{:#}", run(&["--policies=fixed_k50", "--episodes=1"]).err().unwrap());
    assert_contains(&err, "another latency than this run's d = 0: fixed_k30 (d = 3)");
    // Resuming at another latency is another policy's episodes: refused.
    let err = format!("{:#}", run(&["--policies=fixed_k30", "--episodes=2", "--resume"]).err().unwrap());
    assert_contains(&err, "recorded at latency d = 3 and this run's is d = 0");
    // Measured: the ACT in use, this runtime, the named link; recorded with how it was obtained.
    std::fs::remove_file(s.out()).unwrap();
    run(&["--policies=fixed_k30", "--latency-steps=auto", "--link=usb-fs", "--episodes=1"]).unwrap();
    let row = EvalDoc::load(&s.out()).unwrap().policies["fixed_k30"].clone();
    let how = row.latency_source.clone().unwrap();
    assert!(how.starts_with("measured: ") && how.contains("on USB full speed"), "{how}");
    assert!(row.latency_steps >= 1, "a query takes time: {row:?}");
    let bad = Cli::try_parse_from(["eval", "--task=sim_transfer_cube_scripted", "--latency-steps=1.5"]).err().unwrap();
    assert!(bad.to_string().contains("neither `auto` nor a count of control steps"), "{bad}");
    // The oracle's branches do not run the latency yet: refused, not run at d = 0.
    std::fs::remove_file(s.out()).unwrap();
    let err = format!("{:#}", run(&["--policies=oracle_k50_te", "--latency-steps=3", "--episodes=1"]).err().unwrap());
    assert_contains(&err, "runs only at --latency-steps 0 for now");
}
