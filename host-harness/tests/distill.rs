//! Oracle labels and the distilled selector: the labels are the oracle's own
//! episodes with every branch's outcome, a killed recording resumes to the
//! uninterrupted file, and a selector distilled from labels picks the
//! candidate that succeeds, through the exported image.

use std::path::PathBuf;

use host_harness::act::config::Preset;
use host_harness::act::policy::{ActPolicy, Normalization};
use host_harness::policy::strategies::oracle::{BranchOutcome, Oracle, OracleDecision, OracleRun, ORACLE_CANDIDATES};
use host_harness::policy::{run_episode, EpisodeRecord};
use host_harness::selector::distill::{distill, DistillConfig};
use host_harness::selector::export::{export_to_file, ImageFormat};
use host_harness::selector::labels::{record, LabelRequest, LabelledEpisode, LabelsDoc};
use host_harness::sim::env::{AlohaEnv, EarlyTermination, EnvConfig};
use host_harness::sim::task::TaskId;
use selector_core::chunk::ensemble::ACT_DECAY;

const TASK: TaskId = TaskId::ALL[0];
const FAKE_SHA: &str = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff";

fn smoke_act() -> ActPolicy {
    tch::manual_seed(11);
    let preset = Preset::load("smoke").unwrap();
    ActPolicy::new(&preset.model, Normalization::identity(), tch::Device::Cpu).unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("distill-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn request(episodes: usize, resume: bool) -> LabelRequest {
    LabelRequest { task: TASK, base: 50, ensemble_m: ACT_DECAY, seed_start: 300_000, episodes, resume, progress: false }
}

/// Each labelled episode is the oracle's `eval` episode bit for bit, each
/// decision holds one outcome per candidate, and the k' the oracle ran is
/// the best of them (success, then fewer queries, then earlier success).
#[test]
fn labels_are_the_oracles_episodes_with_every_branch() {
    let act = smoke_act();
    let dir = scratch("labels");
    let out = dir.join("labels.json");
    let doc = record(&act, FAKE_SHA, request(2, false), &out).unwrap();
    assert_eq!(doc, LabelsDoc::load(&out).unwrap(), "the file holds what was returned");
    let render = act.config().render_settings();
    let mut env = AlohaEnv::new(
        TASK.task,
        EnvConfig { episode_len: TASK.episode_len(), early_termination: EarlyTermination::Never, render },
    )
    .unwrap();
    for e in &doc.episodes {
        let oracle =
            run_episode(&act, &mut env, e.record.seed, &mut OracleRun::new(Oracle::with_base(50), ACT_DECAY).unwrap())
                .unwrap();
        assert_eq!(e.record, oracle, "seed {}: the labelled episode is the oracle's", e.record.seed);
        assert!(!e.decisions.is_empty(), "an untrained ACT does not succeed at once, so the oracle branches");
        for (i, d) in e.decisions.iter().enumerate() {
            assert_eq!(d.outcomes.len(), ORACLE_CANDIDATES.len());
            assert_eq!(d.features.len(), act.config().feature_dim() as usize);
            assert_eq!(d.chosen, e.record.ks[i], "decision {i} is the path's k'");
            let key = |o: &BranchOutcome| (!o.success, o.queries, o.steps_to_success.unwrap_or(usize::MAX));
            let chosen = ORACLE_CANDIDATES.iter().position(|&k| k == d.chosen).unwrap();
            assert!(d.outcomes.iter().all(|o| key(&d.outcomes[chosen]) <= key(o)), "decision {i}: {:?}", d.outcomes);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A recording stopped after one episode and resumed equals the
/// uninterrupted one; an existing file is never replaced, and a resume of
/// another run is refused.
#[test]
fn a_resumed_recording_equals_the_uninterrupted_one_and_refuses_another_run() {
    let act = smoke_act();
    let dir = scratch("resume");
    let (whole, part) = (dir.join("whole.json"), dir.join("part.json"));
    let uninterrupted = record(&act, FAKE_SHA, request(2, false), &whole).unwrap();
    record(&act, FAKE_SHA, request(1, false), &part).unwrap();
    let err = record(&act, FAKE_SHA, request(2, false), &part).unwrap_err().to_string();
    assert!(err.contains("--resume"), "{err}");
    let other = LabelRequest { base: 30, ..request(2, true) };
    let err = record(&act, FAKE_SHA, other, &part).unwrap_err().to_string();
    assert!(err.contains("another run"), "{err}");
    let resumed = record(&act, FAKE_SHA, request(2, true), &part).unwrap();
    assert_eq!(resumed.episodes, uninterrupted.episodes);
    let err = record(&act, FAKE_SHA, request(1, true), &dir.join("missing.json")).unwrap_err().to_string();
    assert!(err.contains("does not exist"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Synthetic labels: where feature 0 is positive only k' = 1 succeeds,
/// elsewhere every k' does. The distilled image must pick 1 on the first
/// and, through the length bias, 100 on the second, on inputs it never saw.
#[test]
fn a_distilled_selector_picks_the_candidate_that_succeeds() {
    let (d, c) = (12usize, ORACLE_CANDIDATES.len());
    let mut rng = selector_core::testkit::Rng(5);
    let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.uniform() * 2.0 - 1.0).collect() };
    let outcome = |success| BranchOutcome { success, queries: 4, steps_to_success: success.then_some(300) };
    let mut episodes = Vec::new();
    for e in 0..60u64 {
        let decisions = (0..5)
            .map(|step| {
                let features = draw(d);
                let contact = features[0] > 0.0;
                let outcomes = ORACLE_CANDIDATES.iter().map(|&k| outcome(!contact || k == 1)).collect();
                OracleDecision { step, features, chunk_features: vec![0.0; 3 * c], outcomes, chosen: 1 }
            })
            .collect();
        let record = EpisodeRecord {
            seed: 300_000 + e,
            max_reward: 0,
            success: false,
            held_success: false,
            queries: 5,
            steps: 400,
            steps_to_success: None,
            ks: vec![1; 5],
            decision_stages: vec![0; 5],
            targets_hash: 0,
            act_samples: None,
            starved_steps: 0,
            late_choices: 0,
        };
        episodes.push(LabelledEpisode { record, decisions });
    }
    let doc = LabelsDoc {
        task: TASK.to_string(),
        act_sha256: FAKE_SHA.into(),
        numerics: host_harness::act::fingerprint::of(host_harness::act::kernels::ActKernels::DEFAULT),
        base: 50,
        ensemble_m: ACT_DECAY,
        candidates: ORACLE_CANDIDATES.to_vec(),
        episodes,
    };
    let dir = scratch("train");
    let run = dir.join("run");
    let config = DistillConfig { epochs: 60, hidden_dim: 32, length_bias: 2.0, ..DistillConfig::default() };
    let log = distill(&TASK.to_string(), &dir, FAKE_SHA, (d, 100), &[doc.clone()], &[dir.join("l.json")], config, &run)
        .unwrap();
    assert_eq!(log.decisions, (240, 60), "every fifth episode is held out");
    let kept = log.epochs.iter().find(|e| e.epoch == log.kept_epoch).unwrap();
    assert!(kept.holdout_miss_rate.unwrap() < 0.1, "{kept:?}");
    // k' = 1 succeeds everywhere here, so no constant choice misses; 100 would miss every contact.
    assert_eq!(log.constant_choice, (1, Some(0.0)));
    let err = format!(
        "{:#}",
        distill(
            &TASK.to_string(),
            &dir,
            FAKE_SHA,
            (d, 100),
            &[doc.clone()],
            &[dir.join("l.json")],
            DistillConfig::default(),
            &run
        )
        .unwrap_err()
    );
    assert!(err.contains("already holds"), "a second run into the same folder is refused: {err}");
    let other_act = "ff".repeat(32);
    assert!(distill(
        &TASK.to_string(),
        &dir,
        &other_act,
        (d, 100),
        &[doc.clone()],
        &[dir.join("l.json")],
        DistillConfig::default(),
        &dir.join("run2")
    )
    .unwrap_err()
    .to_string()
    .contains("another ACT"));
    let twice = distill(
        &TASK.to_string(),
        &dir,
        FAKE_SHA,
        (d, 100),
        &[doc.clone(), doc.clone()],
        &[dir.join("l.json"), dir.join("m.json")],
        DistillConfig::default(),
        &dir.join("run3"),
    )
    .unwrap_err()
    .to_string();
    assert!(twice.contains("seed 300000 is labelled in both") && twice.contains("m.json"), "{twice}");

    let image = dir.join("distilled.ksel");
    export_to_file(&run, ImageFormat::F32, &image, false, false).unwrap();
    let bytes = selector_core::encode::AlignedImage::from_bytes(&std::fs::read(&image).unwrap());
    let model = selector_core::PaperModel::decode(bytes.as_bytes()).unwrap();
    assert_eq!(model.header().profile.execution, selector_core::Execution::Ensembled);
    let mut scratch = Box::new(selector_core::PaperScratch::new());
    let (mut right, mut total) = (0, 0);
    for _ in 0..200 {
        let x = draw(d);
        if x[0].abs() < 0.1 {
            continue; // too near the boundary to ask
        }
        let want = if x[0] > 0.0 { 1 } else { 100 };
        right += usize::from(model.select(&x, &mut scratch).unwrap().k == want);
        total += 1;
    }
    assert!(right * 100 >= total * 95, "{right} of {total} picks right");
    let _ = std::fs::remove_dir_all(&dir);
}
