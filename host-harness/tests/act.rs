//! ACT in libtorch: shapes, the selector features, all decoder layers in
//! use, overfitting two episodes, checkpoints (round trip, f16, clear
//! errors), padding, deterministic and resumable training, and a smoke
//! train-and-run on recorded scripted episodes.

use std::path::PathBuf;

use host_harness::act::config::{ActConfig, BackboneKind, Preset, TrainConfig};
use host_harness::act::kernels::{ActKernels, Pass};
use host_harness::act::policy::{ActPolicy, CheckpointConfig, Normalization, WeightStorage, CONFIG_FILE, WEIGHTS_FILE};
use host_harness::act::train::{self, batch_rng, make_batch, sample_batch, DataSet, TrainOptions};
use host_harness::dataset::{write_episode, Episode, EpisodeMetadata};
use host_harness::demos::{DemoGenerator, DemoOptions};
use host_harness::policy::{run_episode, Policy, Setup};
use host_harness::sim::env::{AlohaEnv, EnvConfig, RenderSettings};
use host_harness::sim::task::TaskId;
use tch::{Device, Kind, Tensor};

const H: usize = 24;
const W: usize = 32;

/// Torch's generator is global: the tests of this file that seed or draw
/// from it take turns (a draw during another test's training changes that
/// run, and the resume test compares two runs bit for bit).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn temp_dir(tag: &str) -> PathBuf {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
    let dir = std::env::temp_dir().join(format!("hh-act-{tag}-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A tiny model: 2-stage small CNN at 24x32 (6x8 = 48 image tokens), d 16, K 10.
fn tiny_config() -> ActConfig {
    ActConfig {
        chunk_size: 10,
        d_model: 16,
        n_heads: 2,
        dim_feedforward: 32,
        n_encoder_layers: 1,
        n_decoder_layers: 2,
        n_vae_encoder_layers: 1,
        latent_dim: 32,
        dropout: 0.0,
        backbone: BackboneKind::SmallCnn,
        cnn_channels: vec![8, 16],
        image_height: H as i64,
        image_width: W as i64,
        kl_weight: 10.0,
        coord_channels: false,
        image_mean: host_harness::act::config::IMAGENET_MEAN,
        image_std: host_harness::act::config::IMAGENET_STD,
        frozen_batch_norm: false,
        render_as_shipped: false,
    }
}

fn tiny_train(steps: usize) -> TrainConfig {
    TrainConfig {
        batch_size: 8,
        lr: 3e-3,
        lr_backbone: 3e-3,
        weight_decay: 1e-4,
        epochs: 1,
        max_steps: Some(steps),
        validate_every: 10,
        checkpoint_every: 10,
        val_batches: 1,
        val_fraction: 0.0,
        seed: 3,
        f16_weights: false,
        warmup_steps: 0,
        final_lr_fraction: None,
        early_start_fraction: 0.0,
        early_start_steps: 0,
    }
}

/// Synthetic episode `e` of `t` steps: smooth per-dimension trajectories,
/// qpos lagging the actions by one step, and a frame whose colour and a
/// moving bright bar encode the episode and the time.
fn synthetic_episode(e: usize, t: usize) -> Episode {
    let action: Vec<[f32; 14]> = (0..t)
        .map(|k| {
            std::array::from_fn(|i| (0.15 * k as f32 + 0.4 * i as f32 + 1.7 * e as f32).sin() * (1.0 + 0.1 * i as f32))
        })
        .collect();
    let qpos = (0..t).map(|k| action[k.saturating_sub(1)]).collect();
    let mut images = Vec::with_capacity(t * H * W * 3);
    for k in 0..t {
        for y in 0..H {
            for x in 0..W {
                let bar = (x * t / W) == k;
                let base = if e == 0 { [200u8, 40, 40] } else { [40u8, 40, 200] };
                let px = if bar { [255, 255, 255] } else { base.map(|c| c.saturating_add((y * 3) as u8)) };
                images.extend_from_slice(&px);
            }
        }
    }
    Episode { qpos, qvel: vec![[0.0; 14]; t], action, height: H, width: W, images, metadata: None }
}

fn two_episodes() -> DataSet {
    DataSet::from_episodes(vec![synthetic_episode(0, 30), synthetic_episode(1, 30)]).unwrap()
}

fn random_inputs(b: i64) -> (Tensor, Tensor) {
    (
        Tensor::randn([b, 14], (Kind::Float, Device::Cpu)),
        Tensor::randint(256, [b, H as i64, W as i64, 3], (Kind::Uint8, Device::Cpu)),
    )
}

#[test]
fn shapes_and_selector_features() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    tch::manual_seed(0);
    let config = tiny_config();
    assert_eq!(config.feature_map_size(), (6, 8));
    let policy = ActPolicy::new(&config, Normalization::identity(), Device::Cpu).unwrap();
    let (qpos, images) = random_inputs(3);
    let out = policy.infer(&qpos, &images).unwrap();
    assert_eq!(out.chunks.size(), [3, 10, 14]);
    assert_eq!(out.features.size(), [3, 48]);
    assert_eq!(out.chunk(2).len(), 10);
    assert_eq!(out.features_of(1).len(), 48);

    // The features are [mean of image tokens, joint-state token, style token].
    let forward = tch::no_grad(|| policy.model().forward_inference(&qpos, &images, ActKernels::DEFAULT).unwrap());
    assert_eq!(forward.memory.size(), [3, 2 + 48, 16]);
    let m = &forward.memory;
    let expected =
        Tensor::cat(&[m.narrow(1, 2, 48).mean_dim(1, false, Kind::Float), m.select(1, 1), m.select(1, 0)], 1);
    assert!(out.features.allclose(&expected, 1e-6, 1e-6, false));
    // Identity normalisation: the chunk is the network's output.
    assert!(out.chunks.allclose(&forward.actions, 1e-6, 1e-6, false));

    let actions = Tensor::randn([3, 10, 14], (Kind::Float, Device::Cpu));
    let is_pad = Tensor::zeros([3, 10], (Kind::Bool, Device::Cpu));
    let noise = Tensor::randn([3, 32], (Kind::Float, Device::Cpu));
    let train = policy.model().forward_train(&qpos, &images, &actions, &is_pad, &noise, Pass::Train).unwrap();
    assert_eq!(train.actions.size(), [3, 10, 14]);
    assert_eq!(train.mu.size(), [3, 32]);
    assert_eq!(train.logvar.size(), [3, 32]);

    // Wrong image size and wrong qpos width are clear errors.
    let small = Tensor::zeros([3, 12, 16, 3], (Kind::Uint8, Device::Cpu));
    let err = policy.infer(&qpos, &small).unwrap_err().to_string();
    assert!(err.contains("[3, 24, 32, 3]"), "{err}");
    let err = policy.infer(&Tensor::zeros([3, 7], (Kind::Float, Device::Cpu)), &images).unwrap_err().to_string();
    assert!(err.contains("qpos"), "{err}");
    let frame = vec![0u8; 10];
    assert!(policy.infer_frames(&[[0.0; 14]], &[&frame]).unwrap_err().to_string().contains("bytes"));
}

/// [`tiny_config`] with the ResNet18 backbone at 64x96 (2x3 feature map).
fn tiny_resnet_config() -> ActConfig {
    ActConfig {
        backbone: BackboneKind::Resnet18,
        cnn_channels: vec![],
        image_height: 64,
        image_width: 96,
        ..tiny_config()
    }
}

/// Frozen batch norm (LeRobot's and the original ACT's backbone) uses its
/// running statistics in training too and takes no gradient; plain batch
/// norm normalises with the batch's statistics when training.
#[test]
fn frozen_batch_norm_ignores_the_batch_and_is_not_trained() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    let forward = |frozen: bool| {
        tch::manual_seed(5);
        let config = ActConfig { frozen_batch_norm: frozen, ..tiny_resnet_config() };
        let policy = ActPolicy::new(&config, Normalization::identity(), Device::Cpu).unwrap();
        for (name, t) in policy.var_store().variables() {
            let is_bn = name.starts_with("backbone.") && (name.contains(".bn") || name.contains("downsample.1"));
            if name.contains("running_") {
                assert!(!t.requires_grad(), "{name}");
            } else {
                assert_eq!(t.requires_grad(), !(frozen && is_bn), "{name}");
            }
        }
        let qpos = Tensor::randn([3, 14], (Kind::Float, Device::Cpu));
        let images = Tensor::randint(256, [3, 64, 96, 3], (Kind::Uint8, Device::Cpu));
        let actions = Tensor::zeros([3, 10, 14], (Kind::Float, Device::Cpu));
        let is_pad = Tensor::zeros([3, 10], (Kind::Bool, Device::Cpu));
        let noise = Tensor::zeros([3, 32], (Kind::Float, Device::Cpu));
        let m = policy.model();
        let train =
            tch::no_grad(|| m.forward_train(&qpos, &images, &actions, &is_pad, &noise, Pass::Train).unwrap().actions);
        let eval = tch::no_grad(|| {
            m.forward_train(&qpos, &images, &actions, &is_pad, &noise, Pass::Eval(ActKernels::DEFAULT)).unwrap().actions
        });
        (&train - &eval).abs().max().double_value(&[])
    };
    // The training flag also moves the layers from ATen's kernels to the
    // process's inference kernels (oneDNN by default): float rounding, far
    // below what the batch's statistics do to plain batch norm.
    let (frozen, plain) = (forward(true), forward(false));
    assert!(frozen < 1e-4, "frozen batch norm changed with the training flag: {frozen} (plain: {plain})");
    assert!(
        plain > 100.0 * frozen.max(1e-6),
        "plain batch norm should use the batch's statistics when training: {plain}"
    );
}

#[test]
fn resnet18_backbone_gives_stride_32_tokens() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    tch::manual_seed(0);
    let config = tiny_resnet_config();
    assert_eq!(config.feature_map_size(), (2, 3));
    let policy = ActPolicy::new(&config, Normalization::identity(), Device::Cpu).unwrap();
    let qpos = Tensor::zeros([2, 14], (Kind::Float, Device::Cpu));
    let images = Tensor::zeros([2, 64, 96, 3], (Kind::Uint8, Device::Cpu));
    let out = tch::no_grad(|| policy.model().forward_inference(&qpos, &images, ActKernels::DEFAULT).unwrap());
    assert_eq!(out.memory.size(), [2, 2 + 6, 16]);
    assert_eq!(out.actions.size(), [2, 10, 14]);
}

#[test]
fn every_decoder_layer_affects_the_actions() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    tch::manual_seed(1);
    let policy = ActPolicy::new(&tiny_config(), Normalization::identity(), Device::Cpu).unwrap();
    let (qpos, images) = random_inputs(2);
    let before = policy.infer(&qpos, &images).unwrap().chunks;
    let vars = policy.var_store().variables();
    for layer in ["decoder.layer0.ff.fc2.weight", "decoder.layer1.ff.fc2.weight"] {
        let mut w = vars[layer].shallow_clone();
        tch::no_grad(|| {
            let bumped = &w + w.randn_like() * 0.5;
            w.copy_(&bumped);
        });
        let after = policy.infer(&qpos, &images).unwrap().chunks;
        assert!(!after.allclose(&before, 1e-5, 1e-5, false), "changing {layer} did not change the actions");
    }
}

#[test]
fn tiny_model_overfits_two_episodes() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    let data = two_episodes();
    let preset = Preset { description: String::new(), model: tiny_config(), train: tiny_train(300) };
    let options = TrainOptions {
        preset,
        out_dir: None,
        resume: false,
        device: Device::Cpu,
        progress: false,
        init_from: None,
        kernels: ActKernels::DEFAULT,
    };
    let start = std::time::Instant::now();
    let report = train::train(&data, &options).unwrap();
    eprintln!("overfit: {:.1} ms/step", start.elapsed().as_secs_f64() * 1e3 / 300.0);
    let h = &report.state.train_history;
    for (s, l) in h.iter().step_by(25) {
        eprintln!("step {s}: {l:?}");
    }
    assert_eq!(h.len(), 300);
    let mean = |s: &[(usize, train::StepLosses)]| s.iter().map(|(_, l)| l.loss).sum::<f64>() / s.len() as f64;
    let (first, last) = (mean(&h[..5]), mean(&h[h.len() - 10..]));
    assert!(last * 10.0 < first, "loss {first:.4} -> {last:.4}: did not fall 10x");
    // Not only the KL term: the action error itself falls 10x.
    let mean_l1 = |s: &[(usize, train::StepLosses)]| s.iter().map(|(_, l)| l.l1).sum::<f64>() / s.len() as f64;
    let (first_l1, last_l1) = (mean_l1(&h[..5]), mean_l1(&h[h.len() - 10..]));
    assert!(last_l1 * 10.0 < first_l1, "L1 {first_l1:.4} -> {last_l1:.4}: did not fall 10x");
    // With one validation pass at the end on the training episodes.
    assert!(report.val_episodes.is_empty());
    assert!(report.state.best_val_loss.unwrap() < first / 5.0, "{:?}", report.state.val_history);
}

#[test]
fn padded_targets_do_not_change_the_loss() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    tch::manual_seed(2);
    let data = two_episodes();
    let policy = ActPolicy::new(&tiny_config(), data.normalization(&[0, 1]).unwrap(), Device::Cpu).unwrap();
    // Start steps near the end: 27 and 25 leave 3 and 5 real targets of 10.
    let noise: Vec<f32> = (0..3 * 32).map(|i| ((i * 37 % 17) as f32 - 8.0) / 8.0).collect();
    let batch = make_batch(&data, &[(0, 27), (1, 25), (0, 3)], 10, &noise);
    let pad: Vec<bool> = Vec::try_from(batch.is_pad.view([-1])).unwrap();
    assert_eq!(pad.iter().filter(|&&p| p).count(), 7 + 5);
    // The tiny config has no dropout, so the loss is a pure function of the batch.
    let loss = |b: &train::Batch| tch::no_grad(|| train::batch_loss(&policy, b, true).unwrap()).total.double_value(&[]);
    let base = loss(&batch);
    let mask = batch.is_pad.unsqueeze(-1).expand([3, 10, 14], true);
    let garbage = Tensor::full([3, 10, 14], 1e3, (Kind::Float, Device::Cpu));
    let padded_changed =
        train::Batch { actions: batch.actions.where_self(&mask.logical_not(), &garbage), ..clone_batch(&batch) };
    let changed = loss(&padded_changed);
    assert!((base - changed).abs() < 1e-6 * base.abs().max(1.0), "padding changed the loss: {base} vs {changed}");
    // A change to a real target does change it (the check is not vacuous).
    let real_changed = train::Batch { actions: batch.actions.where_self(&mask, &garbage), ..clone_batch(&batch) };
    assert!((loss(&real_changed) - base).abs() > 1.0);
}

fn clone_batch(b: &train::Batch) -> train::Batch {
    train::Batch {
        qpos: b.qpos.copy(),
        images: b.images.copy(),
        actions: b.actions.copy(),
        is_pad: b.is_pad.copy(),
        noise: b.noise.copy(),
        samples: b.samples.clone(),
    }
}

#[test]
fn save_then_load_gives_identical_outputs() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    tch::manual_seed(4);
    let data = two_episodes();
    let policy = ActPolicy::new(&tiny_config(), data.normalization(&[0, 1]).unwrap(), Device::Cpu).unwrap();
    let dir = temp_dir("roundtrip");
    let mut info = CheckpointConfig::new(tiny_config(), Normalization::identity());
    info.data_hash = data.hash.clone();
    info.val_loss = Some(0.25);
    policy.save(&dir, &info).unwrap();
    let (loaded, config) = ActPolicy::load(&dir, Device::Cpu).unwrap();
    assert_eq!(config.data_hash, data.hash);
    assert_eq!(config.val_loss, Some(0.25));
    assert_eq!(loaded.normalization(), policy.normalization());
    let (qpos, images) = random_inputs(4);
    let (a, b) = (policy.infer(&qpos, &images).unwrap(), loaded.infer(&qpos, &images).unwrap());
    assert!(a.chunks.equal(&b.chunks) && a.features.equal(&b.features), "outputs differ after the round trip");

    // f16 storage: half the bytes, outputs close.
    let dir16 = temp_dir("roundtrip16");
    policy.save(&dir16, &CheckpointConfig { weights: WeightStorage::F16, ..info.clone() }).unwrap();
    let size = |d: &PathBuf| std::fs::metadata(d.join(WEIGHTS_FILE)).unwrap().len();
    assert!(size(&dir16) * 10 < size(&dir) * 6, "{} vs {} bytes", size(&dir16), size(&dir));
    let (half, _) = ActPolicy::load(&dir16, Device::Cpu).unwrap();
    let c = half.infer(&qpos, &images).unwrap();
    assert!(c.chunks.allclose(&a.chunks, 5e-2, 5e-2, false));
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&dir16);
}

#[test]
fn corrupt_or_mismatched_checkpoints_give_clear_errors() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    tch::manual_seed(5);
    let policy = ActPolicy::new(&tiny_config(), Normalization::identity(), Device::Cpu).unwrap();
    let dir = temp_dir("bad");
    let info = CheckpointConfig::new(tiny_config(), Normalization::identity());
    policy.save(&dir, &info).unwrap();
    let err = |d: &PathBuf| format!("{:#}", ActPolicy::load(d, Device::Cpu).expect_err("must be rejected"));

    // A config asking for a third decoder layer: that layer's tensors are missing.
    let config_path = dir.join(CONFIG_FILE);
    let original = std::fs::read_to_string(&config_path).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&original).unwrap();
    json["model"]["n_decoder_layers"] = 3.into();
    std::fs::write(&config_path, json.to_string()).unwrap();
    let e = err(&dir);
    assert!(e.contains("decoder.layer2.") && e.contains("missing"), "{e}");

    // Another feed-forward width: a shape mismatch naming the tensor.
    let mut json: serde_json::Value = serde_json::from_str(&original).unwrap();
    json["model"]["dim_feedforward"] = 48.into();
    std::fs::write(&config_path, json.to_string()).unwrap();
    let e = err(&dir);
    assert!(e.contains("ff.fc1.") && e.contains("[48"), "{e}");

    // Fewer decoder layers: the file holds a tensor the model lacks.
    let mut json: serde_json::Value = serde_json::from_str(&original).unwrap();
    json["model"]["n_decoder_layers"] = 1.into();
    std::fs::write(&config_path, json.to_string()).unwrap();
    let e = err(&dir);
    assert!(e.contains("decoder.layer1.") && e.contains("not in the config"), "{e}");

    // A truncated weights file.
    std::fs::write(&config_path, &original).unwrap();
    let weights = dir.join(WEIGHTS_FILE);
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
    let e = err(&dir);
    assert!(e.contains("model.safetensors") && e.contains("safetensors"), "{e}");

    // Garbage config and missing config.
    std::fs::write(&config_path, "{ not json").unwrap();
    assert!(err(&dir).contains("is not an ACT checkpoint config"));
    std::fs::remove_file(&config_path).unwrap();
    assert!(err(&dir).contains("config.json"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn same_seed_same_batches_and_resume_matches_an_uninterrupted_run() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    let data = DataSet::from_episodes((0..5).map(|e| synthetic_episode(e % 2, 20 + e)).collect()).unwrap();
    let a = sample_batch(&data, &[0, 1, 2, 3], 8, 10, 32, &mut batch_rng(7, 3));
    let b = sample_batch(&data, &[0, 1, 2, 3], 8, 10, 32, &mut batch_rng(7, 3));
    let c = sample_batch(&data, &[0, 1, 2, 3], 8, 10, 32, &mut batch_rng(7, 4));
    assert_eq!(a.samples, b.samples);
    assert!(a.actions.equal(&b.actions) && a.images.equal(&b.images) && a.noise.equal(&b.noise));
    assert_ne!(a.samples, c.samples);

    let mut cfg = tiny_train(20);
    cfg.val_fraction = 0.2;
    let preset = Preset { description: String::new(), model: tiny_config(), train: cfg };
    let whole_dir = temp_dir("whole");
    let options = |out: &PathBuf, resume: bool| TrainOptions {
        preset: preset.clone(),
        out_dir: Some(out.clone()),
        resume,
        device: Device::Cpu,
        progress: false,
        init_from: None,
        kernels: ActKernels::DEFAULT,
    };
    let whole = train::train(&data, &options(&whole_dir, false)).unwrap();
    assert_eq!(whole.val_episodes.len(), 1);
    assert_eq!(whole.train_episodes.len(), 4);
    assert!(whole_dir.join("best").join(WEIGHTS_FILE).exists());

    // First 10 steps (a run killed after its step-10 checkpoint), then resume.
    let split_dir = temp_dir("split");
    let mut first_half = preset.clone();
    first_half.train.max_steps = Some(10);
    let opts = TrainOptions { preset: first_half, ..options(&split_dir, false) };
    train::train(&data, &opts).unwrap();
    // The first half ran with max_steps 10: resuming with another training
    // length continues the run, but any other change to the preset is refused.
    let mut other = preset.clone();
    other.train.lr *= 2.0;
    let err =
        format!("{:#}", train::train(&data, &TrainOptions { preset: other, ..options(&split_dir, true) }).unwrap_err());
    assert!(err.contains("another preset"), "{err}");
    let resumed = train::train(&data, &options(&split_dir, true)).unwrap();
    assert_eq!(resumed.state.step, 20);
    // The resumed history before step 10 went through JSON: compare to 1e-12.
    assert_eq!(resumed.state.train_history.len(), 20);
    for ((s1, a), (s2, b)) in resumed.state.train_history.iter().zip(&whole.state.train_history) {
        assert_eq!(s1, s2);
        for (x, y) in [(a.loss, b.loss), (a.l1, b.l1), (a.kl, b.kl)] {
            assert!((x - y).abs() <= 1e-12 * y.abs().max(1.0), "step {s1}: resumed {a:?} vs uninterrupted {b:?}");
        }
    }
    let (qpos, images) = random_inputs(2);
    let (x, y) = (whole.policy.infer(&qpos, &images).unwrap(), resumed.policy.infer(&qpos, &images).unwrap());
    assert!(x.chunks.equal(&y.chunks), "resumed weights differ");
    let _ = std::fs::remove_dir_all(&whole_dir);
    let _ = std::fs::remove_dir_all(&split_dir);
}

#[test]
fn presets_parse_and_bad_presets_are_rejected() {
    for name in ["smoke", "cpu", "paper"] {
        let p = Preset::load(name).unwrap_or_else(|e| panic!("{name}: {e:#}"));
        assert_eq!(p.model.chunk_size, 100, "{name}");
        assert_eq!(p.model.kl_weight, 10.0, "{name}");
        assert_eq!(p.train.weight_decay, 1e-4, "{name}");
    }
    let paper = Preset::load("paper").unwrap();
    assert_eq!((paper.model.d_model, paper.model.dim_feedforward, paper.model.n_decoder_layers), (512, 3200, 7));
    assert_eq!(paper.model.backbone, BackboneKind::Resnet18);
    let text = host_harness::presets::text(host_harness::presets::Family::Act, "smoke").unwrap().0;
    let typo = text.replace("d_model = ", "d_modl = ");
    let e = format!("{:#}", Preset::from_toml(&typo, "typo.toml").unwrap_err());
    assert!(e.contains("d_modl"), "{e}");
    let bad = text.replace("n_heads = 4", "n_heads = 5");
    let e = format!("{:#}", Preset::from_toml(&bad, "bad.toml").unwrap_err());
    assert!(e.contains("n_heads"), "{e}");
    let e = format!("{:#}", Preset::load("no_such_preset").unwrap_err());
    assert!(e.contains("smoke, cpu, paper"), "the refusal lists the shipped presets: {e}");
}

#[test]
fn smoke_preset_trains_on_recorded_episodes_and_drives_the_sim() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    let task: TaskId = "sim_transfer_cube_scripted".parse().unwrap();
    let preset = Preset::load("smoke").unwrap();
    let (h, w) = (preset.model.image_height as usize, preset.model.image_width as usize);
    let render = RenderSettings::plain(h, w);
    let mut generator =
        DemoGenerator::new(task, DemoOptions { render: Some(render), ..DemoOptions::default() }).unwrap();
    let data_dir = temp_dir("smoke-data");
    let mut kept = 0;
    for seed in 0..6 {
        let demo = generator.generate(seed).unwrap();
        if !demo.held_success() {
            continue;
        }
        let rows = |r: &[[f64; 14]]| r.iter().map(|x| x.map(|v| v as f32)).collect::<Vec<_>>();
        let episode = Episode {
            qpos: rows(&demo.qpos),
            qvel: rows(&demo.qvel),
            action: rows(&demo.action),
            height: h,
            width: w,
            images: demo.images.clone(),
            metadata: Some(EpisodeMetadata {
                task_id: task.to_string(),
                seed,
                demo_source: "scripted".into(),
                render,
                weld_torquescale: 0.0,
                generator_params: "{}".into(),
                max_reward: demo.tracker.max_reward,
                held_success: true,
                tracking_iterations: Some(0),
            }),
        };
        write_episode(&data_dir.join(format!("episode_{kept}.hdf5")), &episode, false).unwrap();
        kept += 1;
        if kept == 3 {
            break;
        }
    }
    assert_eq!(kept, 3, "fewer than 3 scripted demonstrations succeeded");

    let out_dir = temp_dir("smoke-out");
    let options = TrainOptions {
        preset,
        out_dir: Some(out_dir.clone()),
        resume: false,
        device: Device::Cpu,
        progress: false,
        init_from: None,
        kernels: ActKernels::DEFAULT,
    };
    let report = train::train_from_dir(&data_dir, &options).unwrap();
    assert_eq!(report.state.step, 30);
    let (policy, config) = ActPolicy::load(&out_dir.join("best"), Device::Cpu).unwrap();
    assert_eq!(config.task, task.to_string());
    assert_eq!(config.data_seeds.len(), 3);
    assert!(config.val_loss.is_some());

    let mut env = AlohaEnv::new(task.task, EnvConfig { episode_len: 120, render, ..EnvConfig::default() }).unwrap();
    let result = run_episode(
        &policy,
        &mut env,
        1000,
        &mut Policy::parse("fixed_k50").unwrap().build(&Setup::rules(100, 0.01)).unwrap(),
    )
    .unwrap();
    assert_eq!(result.steps, 120);
    assert_eq!(result.queries, 3);
    let _ = std::fs::remove_dir_all(&data_dir);
    let _ = std::fs::remove_dir_all(&out_dir);
}

#[test]
fn learning_rate_schedule_warms_up_then_decays_by_cosine() {
    let mut cfg = tiny_train(100);
    assert_eq!(cfg.lr_scale(0, 100), 1.0, "no warm-up, no decay: constant");
    assert_eq!(cfg.lr_scale(99, 100), 1.0);
    cfg.warmup_steps = 10;
    cfg.final_lr_fraction = Some(0.1);
    assert!((cfg.lr_scale(0, 100) - 0.1).abs() < 1e-12, "warm-up starts at 1/warmup");
    assert!((cfg.lr_scale(9, 100) - 1.0).abs() < 1e-12, "warm-up reaches the peak");
    assert!((cfg.lr_scale(10, 100) - 1.0).abs() < 1e-12, "the cosine starts at the peak");
    assert!((cfg.lr_scale(55, 100) - 0.55).abs() < 1e-12, "half-way down the cosine is the mean");
    assert!((cfg.lr_scale(100, 100) - 0.1).abs() < 1e-12, "it ends at the final fraction");
    let scales: Vec<f64> = (10..=100).map(|s| cfg.lr_scale(s, 100)).collect();
    assert!(scales.windows(2).all(|w| w[1] <= w[0]), "the decay never rises");
    cfg.final_lr_fraction = Some(1.5);
    let e = cfg.validate().unwrap_err().to_string();
    assert!(e.contains("final_lr_fraction must be in [0, 1], got 1.5"), "a final fraction above 1 is refused: {e}");
}

#[test]
fn init_starts_from_a_checkpoints_weights_and_refuses_another_architecture() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    let data = two_episodes();
    let source_dir = temp_dir("init-source");
    let preset = Preset { description: String::new(), model: tiny_config(), train: tiny_train(10) };
    let options = TrainOptions {
        preset: preset.clone(),
        out_dir: Some(source_dir.clone()),
        resume: false,
        device: Device::Cpu,
        progress: false,
        init_from: None,
        kernels: ActKernels::DEFAULT,
    };
    train::train(&data, &options).unwrap();
    let last = source_dir.join("last");
    let (source, _) = ActPolicy::load(&last, Device::Cpu).unwrap();

    // One step at a vanishing learning rate (a long warm-up) and another
    // seed: the weights are the source's, not a fresh initialisation.
    let mut gentle = preset.clone();
    gentle.train.max_steps = Some(1);
    gentle.train.seed = 99;
    gentle.train.warmup_steps = 1_000_000_000;
    let init_dir = temp_dir("init-run");
    let run_into = |dir: &PathBuf, p: Preset, from: Option<PathBuf>| {
        train::train(&data, &TrainOptions { preset: p, out_dir: Some(dir.clone()), init_from: from, ..options.clone() })
    };
    let run = |p: Preset, from: Option<PathBuf>| run_into(&init_dir, p, from);
    let report = run(gentle.clone(), Some(last.clone())).unwrap();
    let (qpos, images) = random_inputs(2);
    let a = source.infer(&qpos, &images).unwrap().chunks;
    let b = report.policy.infer(&qpos, &images).unwrap().chunks;
    let diff = (a - b).abs().max().double_value(&[]);
    assert!(diff < 1e-3, "--init did not start from the source weights (max difference {diff})");
    let saved: CheckpointConfig =
        serde_json::from_str(&std::fs::read_to_string(init_dir.join("last").join(CONFIG_FILE)).unwrap()).unwrap();
    assert!(saved.init_from.as_deref().is_some_and(|s| s.contains("step 10")), "the lineage is recorded: {saved:?}");
    // A second run into a folder that holds one is refused; a fresh folder works.
    let err = format!("{:#}", run(gentle.clone(), None).unwrap_err());
    assert!(err.contains("already holds"), "{err}");
    let fresh = run_into(&temp_dir("init-fresh"), gentle.clone(), None).unwrap();
    let c = fresh.policy.infer(&qpos, &images).unwrap().chunks;
    let d = source.infer(&qpos, &images).unwrap().chunks;
    assert!((c - d).abs().max().double_value(&[]) > 1e-2, "a fresh run must differ from the source");

    let mut other = gentle;
    other.model.d_model *= 2;
    let err = format!("{:#}", run_into(&temp_dir("init-other"), other, Some(last)).unwrap_err());
    assert!(err.contains("another architecture"), "{err}");
}

#[test]
fn early_starts_draw_from_the_first_steps_and_zero_changes_nothing() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    use host_harness::act::train::{sample_batch_from, EarlyStarts};
    let data = DataSet::from_episodes((0..4).map(|e| synthetic_episode(e, 60)).collect()).unwrap();
    let eps = [0, 1, 2, 3];
    let all_early = EarlyStarts { fraction: 1.0, steps: 5 };
    let batch = sample_batch_from(&data, &eps, 64, 10, 32, all_early, &mut batch_rng(1, 0));
    assert!(batch.samples.iter().all(|&(_, t)| t < 5), "{:?}", batch.samples);
    let none = sample_batch_from(&data, &eps, 64, 10, 32, EarlyStarts::default(), &mut batch_rng(1, 0));
    let plain = sample_batch(&data, &eps, 64, 10, 32, &mut batch_rng(1, 0));
    assert_eq!(none.samples, plain.samples, "no early starts: the same draws as ACT's sampler");
    let half =
        sample_batch_from(&data, &eps, 400, 10, 32, EarlyStarts { fraction: 0.5, steps: 5 }, &mut batch_rng(1, 0));
    let early = half.samples.iter().filter(|&&(_, t)| t < 5).count();
    // Half early plus the uniform half's 5/60: about 58% of 400.
    assert!((180..290).contains(&early), "{early} of 400 samples started early");
}

#[test]
fn coordinate_channels_widen_the_first_convolution_and_init_keeps_the_function() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    tch::manual_seed(5);
    let plain = ActPolicy::new(&tiny_config(), Normalization::identity(), Device::Cpu).unwrap();
    let coord = ActConfig { coord_channels: true, ..tiny_config() };
    let widened = ActPolicy::new(&coord, Normalization::identity(), Device::Cpu).unwrap();
    let first_conv = |p: &ActPolicy| p.var_store().variables()["backbone.stage0.down.weight"].size();
    assert_eq!(first_conv(&plain)[1], 3);
    assert_eq!(first_conv(&widened)[1], 5, "RGB plus x and y");
    let (qpos, images) = random_inputs(2);
    let before = widened.infer(&qpos, &images).unwrap().chunks;
    train::copy_weights(widened.var_store(), plain.var_store()).unwrap();
    let a = plain.infer(&qpos, &images).unwrap().chunks;
    let b = widened.infer(&qpos, &images).unwrap().chunks;
    // Equal up to rounding: the wider convolution sums its terms in another order, and how
    // depends on the CPU's kernels (2e-6 of a 2.2 output here, over 1e-5 on a CI runner), so
    // the bound is relative to the output's size.
    let scale = a.abs().max().double_value(&[]).max(1.0);
    let rounding = 1e-4 * scale;
    let diff = (&a - &b).abs().max().double_value(&[]);
    assert!(
        diff < rounding,
        "zero coordinate filters: the source's function (max difference {diff}, bound {rounding})"
    );
    assert!((&before - &b).abs().max().double_value(&[]) > 1e-3, "the copy changed the weights");
    // The bound does tell: coordinate filters of the init's size change the function by far more.
    tch::no_grad(|| {
        let mut coordinate_filters = widened.var_store().variables()["backbone.stage0.down.weight"].narrow(1, 3, 2);
        let noise = coordinate_filters.randn_like() * 0.1;
        coordinate_filters.copy_(&noise);
    });
    let c = widened.infer(&qpos, &images).unwrap().chunks;
    let nonzero = (&a - &c).abs().max().double_value(&[]);
    assert!(nonzero > 100.0 * rounding, "non-zero coordinate filters moved the actions by only {nonzero}");
    // The other direction cannot work: a narrower model has nowhere to put x and y.
    let err = format!("{:#}", train::copy_weights(plain.var_store(), widened.var_store()).unwrap_err());
    assert!(err.contains("backbone.stage0.down.weight"), "{err}");
}

#[test]
fn in_place_adamw_follows_the_formula() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    use host_harness::act::train::{adamw_update, BETA1, BETA2, EPS};
    tch::manual_seed(3);
    let opts = (tch::Kind::Float, tch::Device::Cpu);
    // Large enough for libtorch to split the kernels across threads.
    let shape = [257, 333];
    let start = tch::Tensor::randn(shape, opts);
    let mut p = start.copy();
    let (mut m, mut v, mut scratch) = (p.zeros_like(), p.zeros_like(), p.zeros_like());
    // The formula, written out in f64 on the same gradients.
    let double = |t: &tch::Tensor| t.to_kind(tch::Kind::Double);
    let (mut p_ref, mut m_ref, mut v_ref) = (double(&p), double(&m), double(&v));
    let (lr, wd) = (1e-3, 1e-2); // a large decay, so that a wrong one shows
    for t in 1..=5 {
        let g = tch::Tensor::randn(shape, opts);
        let g_before = g.copy();
        let (c1, c2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        adamw_update(&mut p, &mut m, &mut v, &mut scratch, &g, lr, wd, c1, c2);
        assert!(g.equal(&g_before), "the gradient was modified");
        let g = double(&g);
        m_ref = &m_ref * BETA1 + &g * (1.0 - BETA1);
        v_ref = &v_ref * BETA2 + g.square() * (1.0 - BETA2);
        let update = (&m_ref / c1) / ((&v_ref / c2).sqrt() + EPS);
        p_ref = &p_ref * (1.0 - lr * wd) - update * lr;
    }
    let max_diff = |a: &tch::Tensor, b: &tch::Tensor| f64::try_from((double(a) - b).abs().max()).unwrap();
    // f32 rounding of values up to ~5 is ~3e-7; a wrong term moves p by ~lr.
    assert!(max_diff(&m, &m_ref) < 1e-6, "m: {}", max_diff(&m, &m_ref));
    assert!(max_diff(&v, &v_ref) < 1e-6, "v: {}", max_diff(&v, &v_ref));
    assert!(max_diff(&p, &p_ref) < 2e-6, "p: {}", max_diff(&p, &p_ref));
    assert!(max_diff(&start, &p_ref) > 2e-3, "the updates moved nothing");

    // A learning rate of 0 (the end of a decayed schedule) updates the
    // moments and leaves the parameters as they are.
    let before = p.copy();
    let m_before = m.copy();
    let g = tch::Tensor::randn(shape, opts);
    adamw_update(&mut p, &mut m, &mut v, &mut scratch, &g, 0.0, wd, 0.5, 0.5);
    assert!(p.equal(&before), "lr = 0 changed the parameters");
    assert!(!m.equal(&m_before), "lr = 0 must still update the moments");
}

#[test]
fn training_steps_equal_the_accumulated_grad_path_bit_for_bit() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    use host_harness::act::train::{adamw_update, batch_loss, AdamW, Batch, BETA1, BETA2};
    let preset = Preset::load("smoke").unwrap();
    let m = &preset.model;
    let make = || ActPolicy::new(m, Normalization::identity(), Device::Cpu).unwrap();
    let (fast, mut reference) = (make(), make());
    // Start from the same weights (tests share torch's global generator).
    reference.var_store_mut().copy(fast.var_store()).unwrap();
    let (b, k) = (4, m.chunk_size);
    let batch = Batch {
        qpos: Tensor::randn([b, 14], (Kind::Float, Device::Cpu)),
        images: Tensor::randint(256, [b, m.image_height, m.image_width, 3], (Kind::Uint8, Device::Cpu)),
        actions: Tensor::randn([b, k, 14], (Kind::Float, Device::Cpu)),
        is_pad: Tensor::zeros([b, k], (Kind::Bool, Device::Cpu)),
        noise: Tensor::randn([b, m.latent_dim], (Kind::Float, Device::Cpu)),
        samples: Vec::new(),
    };
    let (lr, wd) = (1e-3, 1e-4);
    // The trainer's path: gradients returned by the autograd engine.
    let mut opt = AdamW::new(fast.var_store(), lr, lr, wd, Some(host_harness::act::model::BACKBONE_PREFIX));
    // The textbook path: zero each .grad, backward() sums into it, update.
    let mut vars: Vec<(String, Tensor)> =
        reference.var_store().variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let mut moments: Vec<(Tensor, Tensor, Tensor)> =
        vars.iter().map(|(_, p)| (p.zeros_like(), p.zeros_like(), p.zeros_like())).collect();
    for t in 1..=3 {
        opt.backward_step(&batch_loss(&fast, &batch, false).unwrap().total);
        for (_, p) in &mut vars {
            p.zero_grad();
        }
        batch_loss(&reference, &batch, false).unwrap().total.backward();
        let (c1, c2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        tch::no_grad(|| {
            for ((_, p), (mom, var, scratch)) in vars.iter_mut().zip(&mut moments) {
                let g = p.grad();
                if g.defined() {
                    adamw_update(p, mom, var, scratch, &g, lr, wd, c1, c2);
                }
            }
        });
    }
    let fast_vars = fast.var_store().variables();
    for (name, p) in &vars {
        assert!(fast_vars[name].equal(p), "{name} differs after 3 steps");
    }
    assert_eq!(opt.steps(), 3);
}
