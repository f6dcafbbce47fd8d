//! LeRobot interop on the committed fixture (`tests/fixtures/lerobot/`,
//! written by `cargo xtask lerobot-fixtures` with lerobot 0.6.1): an
//! imported random-weight LeRobot ACT computes LeRobot's chunks, an export
//! carries the same weights back under LeRobot's names, and bad policy
//! folders are refused with the file and field named. No Python runs here.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use host_harness::act::policy::{ActPolicy, WEIGHTS_FILE};
use host_harness::lerobot;
use tch::{Device, Kind, Tensor};

/// Torch's thread count is global; the tests set it one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

/// Largest difference allowed, in normalised action units.
const TOLERANCE: f64 = 1e-4;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot")
}

fn temp_dir(tag: &str) -> PathBuf {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
    let dir = std::env::temp_dir().join(format!("hh-lerobot-{tag}-{}-{nanos}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn expected() -> HashMap<String, Tensor> {
    Tensor::read_safetensors(fixture().join("expected.safetensors")).unwrap().into_iter().collect()
}

fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

/// This project's normalised and de-normalised chunks [3, K, 14] on the
/// fixture's 3 observations.
fn chunks(policy: &ActPolicy, expected: &HashMap<String, Tensor>) -> (Tensor, Tensor) {
    let states = &expected["observation_state"]; // [3, 14] f32
    let frames = &expected["observation_top"]; // [3, 480, 640, 3] u8
    let mut normalized = Vec::new();
    let mut denormalized = Vec::new();
    for i in 0..3 {
        let q = states.get(i).view([1, 14]);
        let img = frames.get(i).unsqueeze(0);
        let out = tch::no_grad(|| {
            policy
                .model()
                .forward_inference(
                    &policy.normalization().normalize_qpos(&q),
                    &img,
                    host_harness::act::kernels::ActKernels::DEFAULT,
                )
                .unwrap()
        });
        normalized.push(out.actions.get(0));
        denormalized.push(policy.infer(&q, &img).unwrap().chunks.get(0));
    }
    (Tensor::stack(&normalized, 0), Tensor::stack(&denormalized, 0))
}

#[test]
fn an_imported_lerobot_act_computes_lerobots_chunks() {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    let out = temp_dir("import");
    let imported = lerobot::policy::import(&fixture().join("policy"), &out).unwrap();
    assert!(imported.model.frozen_batch_norm);
    assert_eq!(imported.model.n_decoder_layers, 2);
    let (policy, info) = ActPolicy::load(&out, Device::Cpu).unwrap();
    assert_eq!(info.lerobot.as_ref().unwrap().n_action_steps, 100);
    let want = expected();
    let (normalized, denormalized) = chunks(&policy, &want);

    let chunk_diff = max_abs(&normalized, &want["chunk_normalized"]);
    // De-normalised differences in normalised units: divided by the action scale.
    let scale = Tensor::from_slice(&policy.normalization().action_std).view([1, 1, 14]);
    let denorm_diff = ((&denormalized - &want["chunk"]).abs() / &scale).max().double_value(&[]);
    // select_action pops the first chunk's rows while fewer than
    // n_action_steps (100) of them were executed: rows 0, 1, 2 of chunk 0.
    let rows = normalized.get(0).narrow(0, 0, 3);
    let select_diff = max_abs(&rows, &want["select_action_normalized"]);
    let select_denorm = max_abs(&denormalized.get(0).narrow(0, 0, 3), &want["select_action"]);
    eprintln!(
        "LeRobot equivalence, max abs difference: normalised chunk {chunk_diff:.3e}, de-normalised chunk \
         {denorm_diff:.3e} (normalised units), select_action {select_diff:.3e} (de-normalised {select_denorm:.3e})"
    );
    let magnitude = want["chunk_normalized"].abs().max().double_value(&[]);
    assert!(magnitude > 0.1, "the fixture's chunks are too small to test anything ({magnitude})");
    for (what, diff) in
        [("normalised chunk", chunk_diff), ("de-normalised chunk", denorm_diff), ("select_action", select_diff)]
    {
        assert!(diff <= TOLERANCE, "{what}: max abs difference {diff:e} > {TOLERANCE:e}");
    }
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn an_export_writes_the_same_tensors_under_lerobots_names() {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(2);
    let (ours, back, again) = (temp_dir("ours"), temp_dir("back"), temp_dir("again"));
    lerobot::policy::import(&fixture().join("policy"), &ours).unwrap();
    lerobot::policy::export(&ours, &back).unwrap();
    let original: HashMap<String, Tensor> =
        Tensor::read_safetensors(fixture().join("policy").join(WEIGHTS_FILE)).unwrap().into_iter().collect();
    let exported: HashMap<String, Tensor> =
        Tensor::read_safetensors(back.join(WEIGHTS_FILE)).unwrap().into_iter().collect();
    let mut names: Vec<&String> = original.keys().collect();
    names.sort();
    let mut exported_names: Vec<&String> = exported.keys().collect();
    exported_names.sort();
    assert_eq!(names, exported_names);
    for name in names {
        let (a, b) = (&original[name], &exported[name]);
        assert_eq!(a.size(), b.size(), "{name}");
        assert_eq!(b.kind(), Kind::Float, "{name}");
        assert_eq!(max_abs(&a.to_kind(Kind::Float), b), 0.0, "{name}");
    }
    // An unchanged import gets LeRobot's own files back.
    for file in ["config.json", "policy_preprocessor.json", "policy_postprocessor.json"] {
        let a: serde_json::Value =
            serde_json::from_slice(&std::fs::read(fixture().join("policy").join(file)).unwrap()).unwrap();
        let b: serde_json::Value = serde_json::from_slice(&std::fs::read(back.join(file)).unwrap()).unwrap();
        assert_eq!(a, b, "{file}");
    }
    // Import of the export: the same network, bit for bit.
    lerobot::policy::import(&back, &again).unwrap();
    let (p1, _) = ActPolicy::load(&ours, Device::Cpu).unwrap();
    let (p2, _) = ActPolicy::load(&again, Device::Cpu).unwrap();
    assert_eq!(p1.normalization(), p2.normalization());
    assert_eq!(p1.config(), p2.config());
    for (name, t) in p1.var_store().variables() {
        assert_eq!(max_abs(&t, &p2.var_store().variables()[&name]), 0.0, "{name}");
    }
    for d in [ours, back, again] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// Copies the fixture's policy folder to a temporary one, with `edit`
/// applied to it.
fn edited(tag: &str, edit: impl FnOnce(&Path)) -> PathBuf {
    let dir = temp_dir(tag);
    std::fs::create_dir_all(&dir).unwrap();
    for entry in std::fs::read_dir(fixture().join("policy")).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), dir.join(entry.file_name())).unwrap();
    }
    edit(&dir);
    dir
}

fn edit_json(path: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(path, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

/// A change to a copied policy folder.
type Edit = Box<dyn FnOnce(&Path)>;

#[test]
fn bad_policy_folders_are_refused_naming_the_file_and_field() {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // (tag, the change, what the error must name)
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "prenorm",
            Box::new(|d: &Path| edit_json(&d.join("config.json"), |v| v["pre_norm"] = true.into())),
            "`pre_norm`",
        ),
        (
            "layers",
            Box::new(|d: &Path| edit_json(&d.join("config.json"), |v| v["n_decoder_layers"] = 3.into())),
            "model.decoder.layers.2",
        ),
        (
            "weights",
            Box::new(|d: &Path| std::fs::write(d.join(WEIGHTS_FILE), b"not safetensors").unwrap()),
            "model.safetensors",
        ),
        (
            "stats",
            Box::new(|d: &Path| {
                std::fs::remove_file(d.join("policy_preprocessor_step_3_normalizer_processor.safetensors")).unwrap()
            }),
            "state file",
        ),
        (
            "step",
            Box::new(|d: &Path| {
                edit_json(&d.join("policy_preprocessor.json"), |v| {
                    v["steps"][1]["registry_name"] = "image_crop_processor".into()
                })
            }),
            "steps[1].registry_name",
        ),
        (
            "mode",
            Box::new(|d: &Path| {
                edit_json(&d.join("policy_postprocessor.json"), |v| {
                    v["steps"][0]["config"]["norm_map"]["ACTION"] = "LOG".into()
                })
            }),
            "norm_map.ACTION",
        ),
    ];
    for (tag, edit, needle) in cases {
        let src = edited(tag, edit);
        let out = temp_dir(&format!("{tag}-out"));
        let err = format!("{:#}", lerobot::policy::import(&src, &out).unwrap_err());
        assert!(err.contains(needle), "{tag}: {err}");
        assert!(!out.exists(), "{tag}: a failed import left {}", out.display());
        std::fs::remove_dir_all(&src).unwrap();
    }
}

/// Largest mean absolute pixel error allowed after the dataset's AV1
/// (crf 30, yuv420p) round trip, in 0..255 levels.
const CODEC_MEAN_TOLERANCE: f64 = 6.0;

fn import_dataset(src: &Path, keys: &lerobot::dataset::Keys) -> (PathBuf, anyhow::Result<lerobot::dataset::Report>) {
    let out = temp_dir("dataset-out");
    let report = lerobot::dataset::import(src, &out, keys, |_, _| {});
    (out, report)
}

#[test]
fn a_lerobot_dataset_becomes_act_episodes() {
    let want = expected_dataset();
    let (out, report) = import_dataset(&fixture().join("dataset"), &Default::default());
    let report = report.unwrap();
    assert_eq!((report.episodes, report.frames, report.image), (2, 40, (48, 64)));
    assert!(!report.velocity);
    let states = Vec::<f32>::try_from(want["state"].view([-1])).unwrap();
    let actions = Vec::<f32>::try_from(want["action"].view([-1])).unwrap();
    let pixels = Vec::<u8>::try_from(want["top"].view([-1])).unwrap();
    let frame = 48 * 64 * 3;
    let (mut total_error, mut worst_frame) = (0.0, 0.0f64);
    for e in 0..2 {
        let episode =
            host_harness::dataset::read_episode(&out.join(host_harness::dataset::episode_file_name(e)), None).unwrap();
        assert_eq!(episode.len(), 20);
        assert_eq!((episode.height, episode.width), (48, 64));
        for t in 0..20 {
            let row = (e * 20 + t) * 14;
            assert_eq!(episode.qpos[t].as_slice(), &states[row..row + 14], "episode {e} state {t}");
            assert_eq!(episode.action[t].as_slice(), &actions[row..row + 14], "episode {e} action {t}");
            assert_eq!(episode.qvel[t], [0.0; 14]);
            let written = &pixels[(e * 20 + t) * frame..(e * 20 + t + 1) * frame];
            let error =
                written.iter().zip(episode.frame(t)).map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs()).sum::<f64>()
                    / frame as f64;
            total_error += error;
            worst_frame = worst_frame.max(error);
        }
    }
    let mean_error = total_error / 40.0;
    eprintln!(
        "dataset import: AV1 round trip, mean abs pixel error {mean_error:.2} (worst frame {worst_frame:.2}) of 255"
    );
    assert!(worst_frame <= CODEC_MEAN_TOLERANCE, "a frame is off by {worst_frame:.2} levels on average");
    // Frames are not shifted: each decoded frame is nearer its own frame than its neighbours.
    let episode =
        host_harness::dataset::read_episode(&out.join(host_harness::dataset::episode_file_name(1)), None).unwrap();
    for t in 1..19 {
        let err = |k: usize| {
            let written = &pixels[(20 + k) * frame..(21 + k) * frame];
            written.iter().zip(episode.frame(t)).map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs()).sum::<f64>()
        };
        assert!(err(t) < err(t - 1) && err(t) < err(t + 1), "episode 1 frame {t} matches another frame");
    }
    std::fs::remove_dir_all(&out).unwrap();
}

fn expected_dataset() -> HashMap<String, Tensor> {
    Tensor::read_safetensors(fixture().join("dataset_expected.safetensors")).unwrap().into_iter().collect()
}

/// Copies the fixture dataset to a temporary folder.
fn dataset_copy(tag: &str) -> PathBuf {
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for entry in std::fs::read_dir(from).unwrap() {
            let entry = entry.unwrap();
            if entry.path().is_dir() {
                copy(&entry.path(), &to.join(entry.file_name()));
            } else {
                std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
            }
        }
    }
    let dir = temp_dir(tag);
    copy(&fixture().join("dataset"), &dir);
    dir
}

#[test]
fn bad_datasets_are_refused_naming_the_file_and_field() {
    let video = "videos/observation.images.top/chunk-000/file-000.mp4";
    // A missing video.
    let src = dataset_copy("no-video");
    std::fs::remove_file(src.join(video)).unwrap();
    let (out, r) = import_dataset(&src, &Default::default());
    let err = format!("{:#}", r.unwrap_err());
    assert!(err.contains("file-000.mp4") && err.contains("missing"), "{err}");
    assert!(!out.exists());
    std::fs::remove_dir_all(&src).unwrap();

    // A video shorter than its episodes (30 of 40 frames, cut by ffmpeg).
    let src = dataset_copy("short-video");
    let status = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-i"])
        .arg(fixture().join("dataset").join(video))
        .args(["-frames:v", "30", "-c", "copy"])
        .arg(src.join(video))
        .status()
        .unwrap();
    assert!(status.success());
    let (out, r) = import_dataset(&src, &Default::default());
    let err = format!("{:#}", r.unwrap_err());
    assert!(err.contains("mismatched frame counts") && err.contains("episode 1"), "{err}");
    assert!(!out.exists());
    std::fs::remove_dir_all(&src).unwrap();

    // A camera the dataset does not have.
    let keys = lerobot::dataset::Keys { image: "observation.images.cam_high".into(), ..Default::default() };
    let (_, r) = import_dataset(&fixture().join("dataset"), &keys);
    let err = format!("{:#}", r.unwrap_err());
    assert!(err.contains("`observation.images.cam_high`") && err.contains("info.json"), "{err}");

    // A corrupt data file.
    let src = dataset_copy("corrupt");
    std::fs::write(src.join("data/chunk-000/file-000.parquet"), b"PAR1 not really").unwrap();
    let (_, r) = import_dataset(&src, &Default::default());
    let err = format!("{:#}", r.unwrap_err());
    assert!(err.contains("data/chunk-000/file-000.parquet"), "{err}");
    std::fs::remove_dir_all(&src).unwrap();

    // An older layout.
    let src = dataset_copy("v21");
    edit_json(&src.join("meta/info.json"), |v| v["codebase_version"] = "v2.1".into());
    let (_, r) = import_dataset(&src, &Default::default());
    assert!(format!("{:#}", r.unwrap_err()).contains("`codebase_version`"));
    std::fs::remove_dir_all(&src).unwrap();
}

/// Runs `bin args` and returns its stdout, failing with its output when it fails.
fn cli(bin: &str, args: &[&str]) -> String {
    let out = std::process::Command::new(bin).args(args).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{bin} {args:?} failed:\n{text}");
    text
}

const HARNESS: &str = env!("CARGO_BIN_EXE_host-harness");

/// import-lerobot -> eval -> train-selector (smoke) -> export -> flash image
/// -> eval with the selector on the emulated MCU, as a user runs them; the
/// MCU's decisions and targets equal the host's.
#[test]
fn an_imported_policy_goes_through_eval_selector_training_export_and_the_mcu() {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = temp_dir("pipeline");
    std::fs::create_dir_all(&dir).unwrap();
    let p = |name: &str| dir.join(name).display().to_string();
    let fixture_policy = fixture().join("policy").display().to_string();
    cli(HARNESS, &["import-lerobot", "--policy", &fixture_policy, "--out", &p("act")]);
    let task = "sim_transfer_cube_scripted";
    // Seeds far from the test (100000+) and validation (200000+) ranges.
    let eval = |policies: &str, episodes: &str| {
        cli(
            HARNESS,
            &[
                "eval",
                "--task",
                task,
                "--act",
                &p("act"),
                "--policies",
                policies,
                "--episodes",
                episodes,
                "--seed-start",
                "900000",
                "--out",
                &p("eval.json"),
            ],
        )
    };
    eval("fixed_k100", "1");
    cli(HARNESS, &["train-selector", "--task", task, "--act", &p("act"), "--out", &p("selector"), "--preset", "smoke"]);
    cli(HARNESS, &["export", "--selector", &p("selector"), "--format", "q8", "--out", &p("selector.q8.ksel")]);
    cli(env!("CARGO_BIN_EXE_mcu"), &["flash-image", "--weights", &p("selector.q8.ksel"), "--out", &p("flash.q8.bin")]);
    eval(&format!("adaptive_q8={},adaptive_mcu_q8={}", p("selector.q8.ksel"), p("flash.q8.bin")), "2");

    let results: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("eval.json")).unwrap()).unwrap();
    let policies = &results["policies"];
    assert_eq!(policies["fixed_k100"]["per_episode"][0]["queries"], 4);
    let (host, mcu) = (&policies["adaptive_q8"]["per_episode"], &policies["adaptive_mcu_q8"]["per_episode"]);
    assert_eq!(host.as_array().unwrap().len(), 2);
    for e in 0..2 {
        assert_eq!(host[e]["steps"], 400);
        for field in ["ks", "queries", "targets_hash"] {
            assert_eq!(host[e][field], mcu[e][field], "episode {e}: {field} differs between host and MCU");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// import-dataset -> train-act: a LeRobot dataset trains this project's ACT.
#[test]
fn train_act_trains_on_an_imported_lerobot_dataset() {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = temp_dir("train");
    std::fs::create_dir_all(&dir).unwrap();
    let p = |name: &str| dir.join(name).display().to_string();
    let dataset = fixture().join("dataset").display().to_string();
    let out = cli(HARNESS, &["import-dataset", "--lerobot", &dataset, "--out", &p("data")]);
    assert!(out.contains("imported 2 episodes, 40 frames"), "{out}");
    cli(
        HARNESS,
        &[
            "train-act",
            "--task",
            "sim_transfer_cube_human",
            "--preset",
            "smoke",
            "--data",
            &p("data"),
            "--out",
            &p("act"),
            "--steps",
            "3",
        ],
    );
    let (policy, info) = ActPolicy::load(&dir.join("act/last"), Device::Cpu).unwrap();
    assert_eq!(info.step, 3);
    assert!(policy.normalization().qpos_std.iter().all(|s| *s > 0.0));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A checkpoint this project trained (ResNet18 backbone) exports with
/// MEAN_STD processors and imports back as the same network; the small CNN
/// is refused naming the field.
#[test]
fn a_resnet_checkpoint_of_this_project_exports_and_a_small_cnn_is_refused() {
    use host_harness::act::config::{BackboneKind, Preset};
    use host_harness::act::policy::{CheckpointConfig, Normalization};
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(11);
    let smoke = Preset::load("smoke").unwrap().model;
    let config = host_harness::act::ActConfig {
        backbone: BackboneKind::Resnet18,
        cnn_channels: vec![],
        image_height: 64,
        image_width: 96,
        ..smoke.clone()
    };
    let norm = Normalization {
        qpos_mean: std::array::from_fn(|i| 0.1 * i as f32),
        qpos_std: [0.5; 14],
        action_mean: std::array::from_fn(|i| -0.2 * i as f32),
        action_std: [2.0; 14],
    };
    let dir = temp_dir("own");
    let policy = ActPolicy::new(&config, norm.clone(), Device::Cpu).unwrap();
    policy.save(&dir.join("act"), &CheckpointConfig::new(config.clone(), norm.clone())).unwrap();
    lerobot::policy::export(&dir.join("act"), &dir.join("lerobot")).unwrap();
    let imported = lerobot::policy::import(&dir.join("lerobot"), &dir.join("again")).unwrap();
    assert_eq!(imported.origin.n_action_steps, config.chunk_size);
    assert_eq!(imported.norm_map.get("ACTION").map(String::as_str), Some("MEAN_STD"));
    let (back, _) = ActPolicy::load(&dir.join("again"), Device::Cpu).unwrap();
    for (name, t) in policy.var_store().variables() {
        assert_eq!(max_abs(&t, &back.var_store().variables()[&name]), 0.0, "{name}");
    }
    // LeRobot divides inputs by std + 1e-8, below f32 resolution at 0.5.
    assert_eq!(back.normalization(), &norm);
    for c in 0..3 {
        assert!((back.config().image_mean[c] - config.image_mean[c]).abs() < 1e-6);
        assert!((back.config().image_std[c] - config.image_std[c]).abs() < 1e-6);
    }
    let qpos = Tensor::randn([2, 14], (Kind::Float, Device::Cpu));
    let images = Tensor::randint(256, [2, 64, 96, 3], (Kind::Uint8, Device::Cpu));
    let (a, b) = (policy.infer(&qpos, &images).unwrap(), back.infer(&qpos, &images).unwrap());
    // In normalised units; LeRobot's image std + 1e-8 moves an f32 by an ulp.
    let diff = max_abs(&a.chunks, &b.chunks) / 2.0;
    assert!(diff <= TOLERANCE, "the re-imported export differs by {diff:e}");

    let small = ActPolicy::new(&smoke, norm.clone(), Device::Cpu).unwrap();
    small.save(&dir.join("small"), &CheckpointConfig::new(smoke.clone(), norm)).unwrap();
    let err = format!("{:#}", lerobot::policy::export(&dir.join("small"), &dir.join("small_lerobot")).unwrap_err());
    assert!(err.contains("`model.backbone`"), "{err}");
    assert!(!dir.join("small_lerobot").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}
