//! The selector pipeline on a small untrained ACT: PPO iterations in MuJoCo
//! with checkpoints and resume, export to f32 and q8 images, and evaluation
//! with the exported image.

use host_harness::act::config::Preset;
use host_harness::act::policy::{ActPolicy, CheckpointConfig, Normalization};
use host_harness::policy::run_episode;
use host_harness::policy::strategies::selector::OnHost;
use host_harness::selector::export::{export_f32, export_q8};
use host_harness::selector::train::{load, train, SelectorCheckpoint, SelectorTrainConfig};
use host_harness::sim::env::{AlohaEnv, EarlyTermination, EnvConfig, RenderSettings};
use host_harness::sim::task::TaskId;
use selector_core::PaperModel;

/// Torch's generator is global: the tests of this file take turns.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A random-weight smoke-preset ACT, saved under `root/act`.
fn smoke_act(root: &std::path::Path) -> (ActPolicy, std::path::PathBuf) {
    let preset = Preset::load("smoke").unwrap();
    let act = ActPolicy::new(&preset.model, Normalization::identity(), tch::Device::Cpu).unwrap();
    let act_dir = root.join("act");
    act.save(&act_dir, &CheckpointConfig::new(preset.model.clone(), Normalization::identity())).unwrap();
    (act, act_dir)
}

#[test]
fn train_resume_export_and_evaluate() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(2);
    let root = std::env::temp_dir().join(format!("selector-pipeline-{}", std::process::id()));
    let out = root.join("selector");
    let _ = std::fs::remove_dir_all(&root);
    let (act, act_dir) = smoke_act(&root);
    let task: TaskId = "sim_transfer_cube_scripted".parse().unwrap();

    let mut cfg = SelectorTrainConfig::new(act.config().feature_dim() as usize, 1, 2);
    cfg.selector.hidden_dim = 16;
    cfg.num_envs = 2;
    cfg.warmup_episodes = 1;
    cfg.ppo.num_minibatches = 1;
    // Resuming a run that does not exist is an error, not a fresh start.
    let err = train(task, &act, &act_dir, &out, cfg.clone(), true, false).unwrap_err().to_string();
    assert!(err.contains("holds no selector run"), "{err}");
    let first = train(task, &act, &act_dir, &out, cfg.clone(), false, false).unwrap();
    // A fresh run into a folder that holds one is refused.
    let err = train(task, &act, &act_dir, &out, cfg.clone(), false, false).unwrap_err().to_string();
    assert!(err.contains("already holds a selector run"), "{err}");
    assert_eq!(first.iteration, 1);
    let after_first = load(&out).unwrap().3.len();
    // Resume and extend to 2 iterations: only the missing one runs.
    cfg.iterations = 2;
    let second = train(task, &act, &act_dir, &out, cfg.clone(), true, false).unwrap();
    assert_eq!(second.iteration, 2);
    assert_eq!(second.log.len(), 2);
    assert_eq!(second.log[0].iteration, first.log[0].iteration);
    let share: f64 = second.log[1].k_share.iter().sum();
    assert!((share - 1.0).abs() < 1e-9);
    // Another configuration is refused.
    let mut other = cfg.clone();
    other.ppo.clip_coef = 0.3;
    let err = train(task, &act, &act_dir, &out, other, true, false).unwrap_err().to_string();
    assert!(err.contains("has another configuration"), "{err}");

    let (_vs, net, _state, features) = load(&out).unwrap();
    // The checkpoint keeps the features of every iteration's decisions (up to
    // FEATURE_MEMORY), not only the last one's.
    assert!(features.len() > after_first && after_first > 0, "{} then {}", after_first, features.len());
    // export writes a new file, replaces only a selector image and only
    // with --replace, and leaves a user's file as it was.
    use host_harness::selector::export::{export_to_file, ImageFormat};
    let image_path = root.join("a.ksel");
    export_to_file(&out, ImageFormat::F32, &image_path, false, false).unwrap();
    let err = format!("{:#}", export_to_file(&out, ImageFormat::F32, &image_path, false, false).unwrap_err());
    assert!(err.contains("pass --replace"), "{err}");
    export_to_file(&out, ImageFormat::Q8, &image_path, true, false).unwrap();
    let notes = root.join("notes.txt");
    std::fs::write(&notes, b"a user's notes").unwrap();
    let err = format!("{:#}", export_to_file(&out, ImageFormat::F32, &notes, true, false).unwrap_err());
    assert!(err.contains("is not a selector image"), "{err}");
    assert_eq!(std::fs::read(&notes).unwrap(), b"a user's notes");
    // The image says what it was trained for: the run's task and its ACT's hash.
    let written = selector_core::encode::AlignedImage::read(&image_path).unwrap();
    let header = selector_core::image::decode(written.as_bytes(), usize::MAX, usize::MAX).unwrap().header;
    let provenance = header.provenance.expect("a new image records its provenance");
    assert_eq!(provenance.task.as_str(), task.to_string());
    let act_sha = host_harness::weights::sha256_file(&act_dir.join("model.safetensors")).unwrap();
    assert_eq!(host_harness::weights::sha256_hex(&provenance.act_sha256), act_sha);

    let f32_image = export_f32(&net, None).unwrap();
    let q8_image = export_q8(&net, &features, None).unwrap();
    for image in [&f32_image, &q8_image] {
        PaperModel::decode(image.as_bytes()).unwrap();
    }
    let render = RenderSettings::plain(act.config().image_height as usize, act.config().image_width as usize);
    let mut env =
        AlohaEnv::new(task.task, EnvConfig { episode_len: 100, early_termination: EarlyTermination::Never, render })
            .unwrap();
    let record = run_episode(&act, &mut env, 42, &mut OnHost::new(f32_image, None).unwrap()).unwrap();
    assert_eq!(record.steps, 100);
    assert!(record.ks.iter().all(|k| cfg.selector.candidates.contains(k)));
    let _ = std::fs::remove_dir_all(&root);
}

/// A run small enough for a test: `iterations` PPO iterations of 2 episodes
/// on 2 environments, hidden width 16.
fn tiny_run(act: &ActPolicy, iterations: usize) -> SelectorTrainConfig {
    let mut cfg = SelectorTrainConfig::new(act.config().feature_dim() as usize, iterations, 2);
    cfg.selector.hidden_dim = 16;
    cfg.num_envs = 2;
    cfg.warmup_episodes = 1;
    cfg.ppo.num_minibatches = 2;
    cfg
}

/// Trains `cfg` uninterrupted into `root/whole`, and into `root/split` with
/// a stop (a kill after the first iteration's checkpoint) and a resume;
/// asserts that both give the same log, weights, optimiser state and
/// features, bit for bit. Returns the two final states.
fn stop_and_resume(
    act: &ActPolicy,
    act_dir: &std::path::Path,
    root: &std::path::Path,
    cfg: &SelectorTrainConfig,
) -> (SelectorCheckpoint, SelectorCheckpoint) {
    let task: TaskId = "sim_transfer_cube_scripted".parse().unwrap();
    let (whole, split) = (root.join("whole"), root.join("split"));
    let uninterrupted = train(task, act, act_dir, &whole, cfg.clone(), false, false).unwrap();
    train(task, act, act_dir, &split, SelectorTrainConfig { iterations: 1, ..cfg.clone() }, false, false).unwrap();
    let resumed = train(task, act, act_dir, &split, cfg.clone(), true, false).unwrap();
    assert_eq!(serde_json::to_string(&resumed.log).unwrap(), serde_json::to_string(&uninterrupted.log).unwrap());
    for file in ["selector.safetensors", "optimizer.safetensors", "features.safetensors"] {
        let (a, b) = (std::fs::read(whole.join(file)).unwrap(), std::fs::read(split.join(file)).unwrap());
        assert!(a == b, "{file} differs after the resume");
    }
    (uninterrupted, resumed)
}

/// N iterations, a stop, then a resume to 2N equals 2N uninterrupted
/// iterations, bit for bit: weights, optimiser state and every logged number.
#[test]
fn a_resumed_run_equals_an_uninterrupted_one_bit_for_bit() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(1);
    tch::manual_seed(4);
    let root = std::env::temp_dir().join(format!("selector-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let (act, act_dir) = smoke_act(&root);
    stop_and_resume(&act, &act_dir, &root, &tiny_run(&act, 2));
    let _ = std::fs::remove_dir_all(&root);
}

/// Under a query budget the cost per query is dual ascent's state: above
/// the budget it rises every iteration, it is logged, and a resumed run
/// continues from the saved cost, bit for bit.
#[test]
fn a_budgeted_run_raises_its_query_cost_and_resumes_bit_for_bit() {
    use host_harness::selector::budget::QueryBudget;
    use host_harness::selector::train::RewardKind;
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(1);
    tch::manual_seed(5);
    let root = std::env::temp_dir().join(format!("selector-budget-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let (act, act_dir) = smoke_act(&root);
    let mut cfg = tiny_run(&act, 3);
    cfg.reward = RewardKind::SemiMarkov;
    // One query per episode: any k' below the episode length is over budget.
    cfg.query_budget = Some(QueryBudget { queries: 1.0, step: 0.01 });

    let (uninterrupted, resumed) = stop_and_resume(&act, &act_dir, &root, &cfg);
    let costs: Vec<f32> = uninterrupted.log.iter().map(|l| l.query_cost.unwrap()).collect();
    assert_eq!(costs[0], cfg.query_cost, "the first iteration pays the starting cost");
    assert!(costs.windows(2).all(|w| w[1] > w[0]), "over budget the cost rises: {costs:?}");
    assert!(uninterrupted.log.iter().all(|l| l.queries_per_episode.unwrap() > 1.0));
    assert!(uninterrupted.query_cost.unwrap() > costs[2]);
    assert_eq!(resumed.query_cost, uninterrupted.query_cost);
    let _ = std::fs::remove_dir_all(&root);
}

/// A selector trained in ensembled execution on chunk-aware input exports
/// that profile, and its image runs in that mode: D is ACT's features plus
/// three per candidate, and the eval executor takes the mode from the image.
#[test]
fn an_ensembled_chunk_aware_selector_trains_exports_and_runs() {
    use host_harness::execution::ExecutionMode;
    use selector_core::{Execution, FeatureSet};
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(6);
    let root = std::env::temp_dir().join(format!("selector-ensembled-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let (act, act_dir) = smoke_act(&root);
    let task: TaskId = "sim_transfer_cube_scripted".parse().unwrap();
    let encoder = act.config().feature_dim() as usize;
    let mut cfg = SelectorTrainConfig::new(encoder, 1, 2);
    cfg.selector.hidden_dim = 16;
    cfg.selector.candidates = vec![10, 30, 100];
    cfg.selector.execution = ExecutionMode::Ensembled;
    cfg.selector.chunk_features = true;
    cfg.num_envs = 2;
    cfg.warmup_episodes = 1;
    cfg.ppo.num_minibatches = 1;
    // D must count the chunk features.
    let err = train(task, &act, &act_dir, &root.join("bad"), cfg.clone(), false, false).unwrap_err().to_string();
    assert!(err.contains("encoder features"), "{err}");
    cfg.selector.input_dim = encoder + 9;
    let out = root.join("selector");
    train(task, &act, &act_dir, &out, cfg.clone(), false, false).unwrap();
    let (_vs, net, _state, features) = load(&out).unwrap();
    assert!(features.iter().all(|f| f.len() == encoder + 9));
    let image = export_f32(&net, None).unwrap();
    let header = PaperModel::decode(image.as_bytes()).unwrap().header().clone();
    assert_eq!(
        (header.profile.execution, header.profile.features),
        (Execution::Ensembled, FeatureSet::EncoderAndChunk)
    );
    assert_eq!(header.encoder_dim(), encoder);
    let render = RenderSettings::plain(act.config().image_height as usize, act.config().image_width as usize);
    let mut env =
        AlohaEnv::new(task.task, EnvConfig { episode_len: 100, early_termination: EarlyTermination::Never, render })
            .unwrap();
    let record = run_episode(&act, &mut env, 42, &mut OnHost::new(image, None).unwrap()).unwrap();
    assert!(record.ks.iter().all(|k| cfg.selector.candidates.contains(k)));
    let _ = std::fs::remove_dir_all(&root);
}

/// Under a latency the rollouts run the loop's latency (the selector
/// trains in the world it is deployed in): a run at d = 4 logs iterations,
/// records its d, and resumes bit for bit; a resume at another d is refused.
#[test]
fn a_run_under_latency_trains_records_its_d_and_resumes_bit_for_bit() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(1);
    tch::manual_seed(6);
    let root = std::env::temp_dir().join(format!("selector-latency-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let (act, act_dir) = smoke_act(&root);
    let mut cfg = tiny_run(&act, 2);
    cfg.latency_steps = 4;
    let (uninterrupted, _) = stop_and_resume(&act, &act_dir, &root, &cfg);
    assert_eq!(uninterrupted.config.latency_steps, 4);
    assert_eq!(uninterrupted.log.len(), 2);
    let task: TaskId = "sim_transfer_cube_scripted".parse().unwrap();
    let stops = SelectorTrainConfig { latency_steps: 0, iterations: 3, ..cfg.clone() };
    let err = train(task, &act, &act_dir, &root.join("whole"), stops, true, false).unwrap_err().to_string();
    assert!(err.contains("another configuration"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}
