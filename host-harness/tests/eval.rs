//! The evaluation harness end to end on a small untrained ACT: every executor
//! runs, query counts follow the strategy, the MCU in the loop reproduces the
//! host selector's episodes bit for bit, and eval.json merges.

use host_harness::act::config::Preset;
use host_harness::act::policy::{ActPolicy, Normalization};
use host_harness::eval::executor::{run_episode, Executor};
use host_harness::eval::report::merge_into;
use host_harness::hil::checks::write_flash;
use host_harness::hil::random_images::{encode, features, random_params, Rng};
use host_harness::hil::{Mcu, McuOptions};
use host_harness::sim::env::{AlohaEnv, EarlyTermination, EnvConfig, RenderSettings};
use host_harness::sim::task::Task;
use selector_core::{Kind, PAPER_CANDIDATES};

const STEPS: usize = 120;

fn setup() -> (ActPolicy, AlohaEnv) {
    tch::manual_seed(11);
    let preset = Preset::load("smoke").unwrap();
    let policy = ActPolicy::new(&preset.model, Normalization::identity(), tch::Device::Cpu).unwrap();
    let render = RenderSettings::plain(preset.model.image_height as usize, preset.model.image_width as usize);
    let env = AlohaEnv::new(
        Task::TransferCube,
        EnvConfig { episode_len: STEPS, early_termination: EarlyTermination::Never, render },
    )
    .unwrap();
    (policy, env)
}

#[test]
fn query_counts_follow_the_strategy() {
    let (policy, mut env) = setup();
    let fixed100 = run_episode(&policy, &mut env, 7, &mut Executor::Fixed { k: 100 }).unwrap();
    assert_eq!((fixed100.steps, fixed100.queries), (STEPS, 2));
    let fixed30 = run_episode(&policy, &mut env, 7, &mut Executor::Fixed { k: 30 }).unwrap();
    assert_eq!(fixed30.queries, 4);
    let ensemble = run_episode(&policy, &mut env, 7, &mut Executor::TemporalEnsemble { m: 0.01 }).unwrap();
    assert_eq!(ensemble.queries, STEPS);
    // The same seed and strategy give the same episode.
    let again = run_episode(&policy, &mut env, 7, &mut Executor::Fixed { k: 30 }).unwrap();
    assert_eq!(again, fixed30);
    assert!(run_episode(&policy, &mut env, 7, &mut Executor::Fixed { k: 101 }).is_err());
}

#[test]
fn mcu_in_the_loop_matches_the_host_selector() {
    let (policy, mut env) = setup();
    let d = policy.config().feature_dim() as usize;
    let mut rng = Rng(5);
    let params = random_params(&mut rng, d, 32, &PAPER_CANDIDATES, 100);
    let image = encode(&params, Kind::F32, &features(&mut rng, &params, 8));
    let flash = write_flash(Some(image.as_bytes()), "eval-mcu").unwrap();
    let mut host = Executor::Adaptive { image };
    let mut mcu = Executor::Mcu { mcu: Box::new(Mcu::spawn(&flash, McuOptions::default()).unwrap()), next_seq: 0 };
    let mut host_eps = Vec::new();
    for seed in [3u64, 4] {
        let a = run_episode(&policy, &mut env, seed, &mut host).unwrap();
        let b = run_episode(&policy, &mut env, seed, &mut mcu).unwrap();
        assert!(!a.ks.is_empty() && a.ks.iter().all(|k| PAPER_CANDIDATES.contains(k)));
        assert_eq!(a, b, "the MCU episode differs from the host's");
        host_eps.push(a);
    }

    let dir = std::env::temp_dir().join(format!("eval-merge-{}", std::process::id()));
    let path = dir.join("eval.json");
    let _ = std::fs::remove_file(&path);
    let vanilla: Vec<_> = [3u64, 4]
        .iter()
        .map(|&s| run_episode(&policy, &mut env, s, &mut Executor::Fixed { k: 100 }).unwrap())
        .collect();
    merge_into(&path, "sim_transfer_cube_scripted", 3, &[("fixed_k100".into(), vanilla)]).unwrap();
    let doc = merge_into(&path, "sim_transfer_cube_scripted", 3, &[("adaptive_f32".into(), host_eps)]).unwrap();
    assert_eq!(doc["policies"]["fixed_k100"]["episodes"], 2, "merging must keep earlier policies");
    assert_eq!(doc["policies"]["adaptive_f32"]["episodes"], 2);
    assert!(doc["mcnemar_p"]["adaptive_f32_vs_vanilla"].as_f64().is_some());
    assert!(
        merge_into(&path, "sim_insertion_scripted", 3, &[]).is_err(),
        "a file of another task must not be overwritten"
    );
}

#[test]
fn table_has_a_row_per_task_and_policy_and_keeps_the_text_around_its_markers() {
    let dir = std::env::temp_dir().join(format!("eval-table-{}", std::process::id()));
    let doc = |task: &str, rate: f64| {
        serde_json::json!({
            "task": task, "seed_start": 100000,
            "policies": {
                "fixed_k100": {"episodes": 200, "successes": (rate * 200.0) as u64, "success_rate": rate,
                    "wilson95": [rate - 0.05, rate + 0.05], "held_successes": 10, "mean_act_queries": 4.0,
                    "mean_steps_to_success": 250.0},
                "adaptive_f32": {"episodes": 200, "successes": 150, "success_rate": 0.75, "wilson95": [0.69, 0.8],
                    "held_successes": 150, "mean_act_queries": 9.5, "mean_steps_to_success": null,
                    "k_entropy": 1.234, "top_k_share": 0.4}
            },
            "mcnemar_p": {"adaptive_f32_vs_vanilla": 0.0123}
        })
    };
    for (task, rate) in [("sim_insertion_scripted", 0.4), ("sim_transfer_cube_scripted", 0.8)] {
        std::fs::create_dir_all(dir.join(task)).unwrap();
        std::fs::write(dir.join(task).join("eval.json"), doc(task, rate).to_string()).unwrap();
    }
    let files = vec![dir.join("sim_insertion_scripted/eval.json"), dir.join("sim_transfer_cube_scripted/eval.json")];
    let table = host_harness::eval::table::markdown(&files).unwrap();
    let rows: Vec<&str> = table.lines().skip(2).collect();
    assert_eq!(rows.len(), 4, "{table}");
    assert!(
        rows[0].starts_with("| sim_insertion_scripted | fixed_k100 | 200 | 40.0 | [35.0, 45.0] | 5.0 | 4.0 | 250 |"),
        "{}",
        rows[0]
    );
    assert!(rows[1].contains("| 0.012 | 1.23 / 40 |"), "McNemar p and the k' mix: {}", rows[1]);
    assert!(rows[1].contains("| 9.5 | - |"), "no steps to success is a dash: {}", rows[1]);

    let readme = dir.join("README.md");
    std::fs::write(&readme, "# Results\nintro\n<!-- table -->\nold rows\n<!-- /table -->\nafter\n").unwrap();
    let args = host_harness::eval::cli::TableArgs { results: dir.clone(), out: Some(readme.clone()) };
    host_harness::eval::cli::table(&args).unwrap();
    let text = std::fs::read_to_string(&readme).unwrap();
    assert!(text.starts_with("# Results\nintro\n<!-- table -->\n| task |"), "{text}");
    assert!(text.ends_with("<!-- /table -->\nafter\n") && !text.contains("old rows"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn resumed_and_sharded_runs_fill_in_the_missing_seeds_only() {
    use host_harness::act::policy::CheckpointConfig;
    use host_harness::eval::cli::{eval, EvalArgs, SelectorSite};
    let (policy, _) = setup();
    let dir = std::env::temp_dir().join(format!("eval-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let act = dir.join("act");
    policy.save(&act, &CheckpointConfig::new(policy.config().clone(), Normalization::identity())).unwrap();
    let out = dir.join("eval.json");
    let args = |episodes: usize, resume: bool, shard: Option<&str>| {
        let mut argv = vec![
            "eval".to_string(),
            "--task=sim_transfer_cube_scripted".into(),
            format!("--act={}", act.display()),
            "--policies=fixed_k100".into(),
            format!("--episodes={episodes}"),
            "--seed-start=40".into(),
            format!("--out={}", out.display()),
        ];
        if resume {
            argv.push("--resume".into());
        }
        if let Some(s) = shard {
            argv.push(format!("--shard={s}"));
        }
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            eval: EvalArgs,
        }
        let cli: Cli = clap::Parser::try_parse_from(argv).unwrap();
        assert_eq!(cli.eval.executor, SelectorSite::Host);
        cli.eval
    };
    let seeds = |doc: &serde_json::Value| -> Vec<u64> {
        doc["policies"]["fixed_k100"]["per_episode"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["seed"].as_u64().unwrap())
            .collect()
    };
    let read = || -> serde_json::Value { serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap() };

    assert!(eval(&args(3, false, Some("0/2"))).is_err(), "--shard without --resume must be refused");
    eval(&args(3, true, Some("1/2"))).unwrap();
    assert_eq!(seeds(&read()), vec![41]);
    eval(&args(3, true, Some("0/2"))).unwrap();
    let sharded = read();
    assert_eq!(seeds(&sharded), vec![40, 41, 42], "the shards' episodes are merged by seed");
    eval(&args(4, true, None)).unwrap();
    let extended = read();
    assert_eq!(seeds(&extended), vec![40, 41, 42, 43]);
    let first3 =
        |doc: &serde_json::Value| doc["policies"]["fixed_k100"]["per_episode"].as_array().unwrap()[..3].to_vec();
    assert_eq!(first3(&extended), first3(&sharded), "resuming must keep the recorded episodes");
    // A fresh run replaces the policy's episodes, and equals the pieced-together one.
    eval(&args(4, false, None)).unwrap();
    let fresh = read();
    assert_eq!(fresh["policies"]["fixed_k100"], extended["policies"]["fixed_k100"]);
    eval(&args(2, false, None)).unwrap();
    assert_eq!(seeds(&read()), vec![40, 41], "without --resume the new episodes replace the old");
    let _ = std::fs::remove_dir_all(&dir);
}
