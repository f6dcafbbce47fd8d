//! The evaluation harness end to end on a small untrained ACT: every executor
//! runs, query counts follow the strategy, the MCU in the loop reproduces the
//! host selector's episodes bit for bit, and eval.json merges.

use host_harness::act::config::Preset;
use host_harness::act::kernels::ActKernels;
use host_harness::act::policy::{ActPolicy, Normalization};
use host_harness::eval::schema::{EvalDoc, PolicyIdentity};
use host_harness::hil::checks::write_flash;
use host_harness::hil::{Mcu, McuOptions};
use host_harness::policy::name::PolicyRule;
use host_harness::policy::strategies::firmware::OnMcu;
use host_harness::policy::strategies::gripper_cut::GripperCut;
use host_harness::policy::strategies::selector::OnHost;
use host_harness::policy::strategies::speed_cut::SpeedCut;
use host_harness::policy::strategies::uncertainty_cut::UncertaintyCut;
use host_harness::policy::strategies::CutParams;
use host_harness::policy::{run_episode, Policy, Setup, Strategy, MIN_CUT};
use host_harness::sim::env::{AlohaEnv, EarlyTermination, EnvConfig, RenderSettings};
use host_harness::sim::task::Task;
use selector_core::chunk::ensemble::ACT_DECAY;
use selector_core::testkit::{encode, features, random_params, Rng};
use selector_core::{Execution, FeatureSet, Kind, Profile, PAPER_CANDIDATES};

const STEPS: usize = 120;

/// The registry's runner of the rule `name`, on chunks of 100 actions with ACT's decay.
fn rule(name: &str) -> Box<dyn Strategy> {
    Policy::parse(name).unwrap().build(&Setup::rules(100, ACT_DECAY)).unwrap()
}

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
    let fixed100 = run_episode(&policy, &mut env, 7, &mut rule("fixed_k100")).unwrap();
    assert_eq!((fixed100.steps, fixed100.queries), (STEPS, 2));
    let fixed30 = run_episode(&policy, &mut env, 7, &mut rule("fixed_k30")).unwrap();
    assert_eq!(fixed30.queries, 4);
    let ensemble = run_episode(&policy, &mut env, 7, &mut rule("temporal_ensemble")).unwrap();
    assert_eq!(ensemble.queries, STEPS);
    // The same seed and strategy give the same episode.
    let again = run_episode(&policy, &mut env, 7, &mut rule("fixed_k30")).unwrap();
    assert_eq!(again, fixed30);
    let err = Policy::parse("fixed_k101").unwrap().build(&Setup::rules(100, ACT_DECAY)).err().unwrap();
    assert!(err.to_string().contains("k = 101 is longer than ACT's chunk (100 actions)"), "{err:#}");
}

#[test]
fn ensembled_execution_keeps_the_query_count_and_equals_plain_when_chunks_do_not_overlap() {
    let (policy, mut env) = setup();
    let ensembled = |k| rule(&format!("fixed_k{k}_te"));
    // k = K: one chunk covers each step, so the targets are the chunk's own.
    let plain = run_episode(&policy, &mut env, 7, &mut rule("fixed_k100")).unwrap();
    assert_eq!(run_episode(&policy, &mut env, 7, &mut ensembled(100)).unwrap(), plain);
    // k = 10: ten times the queries, and the average of overlapping chunks moves the targets.
    let plain10 = run_episode(&policy, &mut env, 7, &mut rule("fixed_k10")).unwrap();
    let te10 = run_episode(&policy, &mut env, 7, &mut ensembled(10)).unwrap();
    assert_eq!((te10.queries, plain10.queries), (12, 12));
    assert_ne!(te10.targets_hash, plain10.targets_hash);
}

/// The oracle tries the base rule's own choice at every decision, so it is
/// never worse than `fixed_k<base>_te` on a seed: it succeeds where the rule
/// does, and where the rule fails it spends no more queries.
#[test]
fn the_rollout_oracle_is_never_worse_than_its_base_rule() {
    let (policy, mut env) = setup();
    let base = 30;
    for seed in [7, 8] {
        let base_rule = run_episode(&policy, &mut env, seed, &mut rule(&format!("fixed_k{base}_te"))).unwrap();
        let oracle = run_episode(&policy, &mut env, seed, &mut rule(&format!("oracle_k{base}_te"))).unwrap();
        assert!(oracle.success >= base_rule.success, "seed {seed}");
        if !base_rule.success {
            assert!(oracle.queries <= base_rule.queries, "seed {seed}: {} > {}", oracle.queries, base_rule.queries);
        }
        assert_eq!(oracle.steps, STEPS, "the executed path runs the whole episode");
        assert_eq!(oracle.queries, oracle.ks.len(), "only the executed path's queries count");
        let candidates = host_harness::policy::strategies::oracle::ORACLE_CANDIDATES;
        assert!(oracle.ks.iter().all(|k| candidates.contains(k)), "{:?}", oracle.ks);
        let again = run_episode(&policy, &mut env, seed, &mut rule(&format!("oracle_k{base}_te"))).unwrap();
        assert_eq!(again, oracle, "seed {seed}: the oracle is deterministic");
    }
}

#[test]
fn cut_rules_cut_within_the_chunk_and_the_uncertainty_cut_counts_its_samples() {
    let (policy, mut env) = setup();
    let at = |threshold| CutParams { threshold, execution: Execution::Plain };
    let rules: [(&str, Box<dyn PolicyRule>); 3] = [
        ("speed", Box::new(SpeedCut(at(1e6)))),
        ("gripper", Box::new(GripperCut(at(-1.0)))),
        ("uncertainty", Box::new(UncertaintyCut(at(0.0)))),
    ];
    for (rule, cut) in rules {
        let mut strategy = cut.build(&Setup::rules(100, ACT_DECAY)).unwrap();
        let e = run_episode(&policy, &mut env, 7, &mut strategy).unwrap();
        // Each threshold makes its rule cut at the first step it may: the
        // minimum length (the gripper cut right after a change at step 9).
        assert!(e.ks.iter().all(|&k| k as usize == MIN_CUT), "{rule:?}: {:?}", e.ks);
        let samples = (rule == "uncertainty").then_some(e.queries * 9);
        assert_eq!(e.act_samples, samples, "{rule:?}");
    }
}

/// The stale-plan trigger only ever shortens a chunk: with a threshold no
/// change reaches it runs as its base rule, bit for bit; with threshold 0
/// it cuts every chunk it can, at the minimum length, and records the
/// steps that ran.
#[test]
fn the_stale_plan_trigger_shortens_chunks_and_is_its_base_rule_when_it_never_fires() {
    let (policy, mut env) = setup();
    let base = run_episode(&policy, &mut env, 7, &mut rule("fixed_k50_te")).unwrap();
    assert_eq!(run_episode(&policy, &mut env, 7, &mut rule("stale_cut_1000000000_k50_te")).unwrap(), base);
    let cut = run_episode(&policy, &mut env, 7, &mut rule("stale_cut_0_k50_te")).unwrap();
    assert_eq!(cut.steps, STEPS);
    assert_eq!(cut.queries, cut.ks.len());
    assert!(cut.queries > base.queries, "{} <= {}", cut.queries, base.queries);
    let (last, rest) = cut.ks.split_last().unwrap();
    assert!(rest.iter().all(|&k| k as usize == MIN_CUT), "{:?}", cut.ks);
    // The episode ends inside the last chunk, which keeps the k' it was given.
    let before_last: usize = rest.iter().map(|&k| k as usize).sum();
    assert!(before_last < STEPS && STEPS <= before_last + *last as usize && *last as usize <= 50);
}

#[test]
fn an_ensembled_chunk_aware_selector_runs_in_its_mode() {
    let (policy, mut env) = setup();
    let candidates = [10u16, 30, 100];
    let d = policy.config().feature_dim() as usize + 3 * candidates.len();
    let mut rng = Rng(9);
    let mut params = random_params(&mut rng, d, 32, &candidates, 100);
    params.profile = Profile { execution: Execution::Ensembled, features: FeatureSet::EncoderAndChunk };
    let image = encode(&params, Kind::F32, &features(&mut rng, &params, 8));
    let e = run_episode(&policy, &mut env, 3, &mut OnHost::new(image.clone(), None).unwrap()).unwrap();
    assert!(!e.ks.is_empty() && e.ks.iter().all(|k| candidates.contains(k)), "{:?}", e.ks);
    // Run plainly, the same image is refused.
    let mut wrong = OnHost::in_mode(image, Execution::Plain, None).unwrap();
    let err = run_episode(&policy, &mut env, 3, &mut wrong).unwrap_err().to_string();
    assert!(err.contains("trained for Ensembled execution"), "{err}");
}

#[test]
fn mcu_in_the_loop_matches_the_host_selector() {
    let (policy, mut env) = setup();
    let d = policy.config().feature_dim() as usize;
    let mut rng = Rng(5);
    let params = random_params(&mut rng, d, 32, &PAPER_CANDIDATES, 100);
    let image = encode(&params, Kind::F32, &features(&mut rng, &params, 8));
    let flash = write_flash(Some(image.as_bytes()), "eval-mcu").unwrap();
    let mut host = OnHost::new(image, None).unwrap();
    let mut mcu = OnMcu::new(Mcu::spawn(&flash, McuOptions::default()).unwrap());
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
    std::fs::create_dir_all(&dir).unwrap();
    let vanilla: Vec<_> =
        [3u64, 4].iter().map(|&s| run_episode(&policy, &mut env, s, &mut rule("fixed_k100")).unwrap()).collect();
    let mut doc = EvalDoc::load_or_new(&path, "sim_transfer_cube_scripted", 3).unwrap();
    doc.set_policy("fixed_k100", vanilla, PolicyIdentity::default(), None);
    std::fs::write(&path, doc.to_text().unwrap()).unwrap();
    let mut doc = EvalDoc::load_or_new(&path, "sim_transfer_cube_scripted", 3).unwrap();
    doc.set_policy("adaptive_f32", host_eps, PolicyIdentity::default(), None);
    std::fs::write(&path, doc.to_text().unwrap()).unwrap();
    let doc = EvalDoc::load(&path).unwrap();
    assert_eq!(doc.policies["fixed_k100"].episodes, 2, "merging must keep earlier policies");
    assert_eq!(doc.policies["adaptive_f32"].episodes, 2);
    assert!(doc.mcnemar_p.contains_key("adaptive_f32_vs_vanilla"));
    let err = EvalDoc::load_or_new(&path, "sim_insertion_scripted", 3).unwrap_err().to_string();
    assert!(
        err.contains("holds task sim_transfer_cube_scripted, not sim_insertion_scripted"),
        "a file of another task must not be merged into: {err}"
    );
}

/// The firmware's stale-plan trigger, fed the joints measured after every
/// step, cuts the same chunks at the same steps as the host's rule, and its
/// targets are the host's exact ensembling bit for bit: with threshold 0
/// every chunk at the minimum length (10 chunks cover a step, the most the
/// trigger allows, all buffered on the MCU), and at a threshold where some
/// chunks run to the cap.
#[test]
fn the_stale_plan_trigger_on_the_mcu_matches_the_host() {
    use selector_core::link::ExecutorConfig;
    let (policy, mut env) = setup();
    let flash = write_flash(None, "eval-mcu-stale").unwrap();
    for threshold in [0.0f32, 0.02] {
        let mut mcu = Mcu::spawn(&flash, McuOptions::default()).unwrap();
        mcu.configure(ExecutorConfig {
            max_k: 50,
            stale_threshold: Some(threshold),
            stale_min_steps: MIN_CUT as u16,
            ensembled_fallback: true,
            ..ExecutorConfig::default()
        })
        .unwrap();
        let mut on_mcu = OnMcu::new(mcu).measured();
        let mut host = rule(&format!("stale_cut_{threshold}_k50_te"));
        for seed in [3u64, 4] {
            let a = run_episode(&policy, &mut env, seed, &mut host).unwrap();
            let b = run_episode(&policy, &mut env, seed, &mut on_mcu).unwrap();
            assert_eq!(a, b, "threshold {threshold}, seed {seed}: the MCU episode differs from the host's");
            if threshold == 0.0 {
                assert!(a.ks[..a.ks.len() - 1].iter().all(|&k| k as usize == MIN_CUT), "{:?}", a.ks);
            }
        }
    }
}

/// A selector with the stale-plan trigger (`adaptive_te_stale_<x>`): the
/// selector picks k', the trigger ends chunks early, and the MCU (image
/// flashed, trigger configured, joints in every Tick) equals the host bit
/// for bit. With threshold 0 every chunk the selector gives more than
/// MIN_CUT steps is cut at MIN_CUT, so the trigger did act.
#[test]
fn a_selector_with_the_stale_plan_trigger_on_the_mcu_matches_the_host() {
    use selector_core::link::ExecutorConfig;
    let (policy, mut env) = setup();
    let d = policy.config().feature_dim() as usize;
    let mut rng = Rng(11);
    let mut params = random_params(&mut rng, d, 32, &PAPER_CANDIDATES, 100);
    params.profile = Profile { execution: Execution::Ensembled, features: FeatureSet::Encoder };
    let image = encode(&params, Kind::F32, &features(&mut rng, &params, 8));
    let flash = write_flash(Some(image.as_bytes()), "eval-mcu-selector-stale").unwrap();
    let alone = run_episode(&policy, &mut env, 3, &mut OnHost::new(image.clone(), None).unwrap()).unwrap();
    for threshold in [0.0f32, 0.02] {
        let mut host = OnHost::new(image.clone(), Some(threshold)).unwrap();
        let mut mcu = Mcu::spawn(&flash, McuOptions::default()).unwrap();
        mcu.configure(ExecutorConfig {
            max_k: 0,
            stale_threshold: Some(threshold),
            stale_min_steps: MIN_CUT as u16,
            ensembled_fallback: false,
            ..ExecutorConfig::default()
        })
        .unwrap();
        let mut on_mcu = OnMcu::new(mcu).measured();
        for seed in [3u64, 4] {
            let a = run_episode(&policy, &mut env, seed, &mut host).unwrap();
            let b = run_episode(&policy, &mut env, seed, &mut on_mcu).unwrap();
            assert_eq!(a, b, "threshold {threshold}, seed {seed}: the MCU episode differs from the host's");
            if threshold == 0.0 {
                let rest = &a.ks[..a.ks.len() - 1];
                assert!(rest.iter().all(|&k| k as usize <= MIN_CUT), "{:?}", a.ks);
                if seed == 3 {
                    assert!(a.queries > alone.queries, "the trigger never cut: {:?} vs {:?}", a.ks, alone.ks);
                }
            }
        }
    }
}

#[test]
fn table_has_a_row_per_task_and_policy_and_keeps_the_text_around_its_markers() {
    use host_harness::eval::schema::EpisodeRecord;
    let dir = std::env::temp_dir().join(format!("eval-table-{}", std::process::id()));
    let episodes =
        |successes: usize, held: usize, queries: usize, steps_to_success: Option<usize>| -> Vec<EpisodeRecord> {
            (0..200)
                .map(|i| EpisodeRecord {
                    seed: 100_000 + i as u64,
                    max_reward: 4,
                    success: i < successes,
                    held_success: i < held,
                    queries,
                    steps: 400,
                    steps_to_success: steps_to_success.filter(|_| i < successes),
                    ks: vec![100; queries],
                    decision_stages: vec![0; queries],
                    targets_hash: 0,
                    act_samples: None,
                    starved_steps: 0,
                    late_choices: 0,
                })
                .collect()
        };
    let doc = |task: &str, rate: f64| {
        let mut doc = EvalDoc::new(task, 100000);
        doc.set_policy(
            "fixed_k100",
            episodes((rate * 200.0) as usize, 10, 4, Some(250)),
            PolicyIdentity::default(),
            None,
        );
        let mut adaptive = episodes(150, 150, 9, None);
        for e in adaptive.iter_mut().take(100) {
            e.queries = 10; // 9.5 queries per episode on average
        }
        doc.set_policy("adaptive_f32", adaptive, PolicyIdentity::default(), None);
        let v = doc.policies.get_mut("fixed_k100").unwrap();
        v.wilson95 = [rate - 0.05, rate + 0.05];
        let a = doc.policies.get_mut("adaptive_f32").unwrap();
        (a.k_entropy, a.top_k_share) = (1.234, 0.4);
        doc.mcnemar_p.insert("adaptive_f32_vs_vanilla".into(), 0.0123);
        doc
    };
    for (task, rate) in [("sim_insertion_scripted", 0.4), ("sim_transfer_cube_scripted", 0.8)] {
        let out = guarded_io::Output::file(&dir.join(task).join("eval.json")).open().unwrap();
        doc(task, rate).save(&out).unwrap();
    }
    let files = vec![dir.join("sim_insertion_scripted/eval.json"), dir.join("sim_transfer_cube_scripted/eval.json")];
    let table = host_harness::eval::table::markdown(&files, false).unwrap();
    let rows: Vec<&str> = table.lines().skip(2).take_while(|l| l.starts_with('|')).collect();
    assert_eq!(rows.len(), 4, "{table}");
    // The matched-frontier section: no fixed_k<N>_te rule in these files.
    assert!(table.contains("| sim_insertion_scripted | adaptive_f32 | - (9.5) | none at this budget |"), "{table}");
    assert!(
        rows[0]
            .starts_with("| sim_insertion_scripted | fixed_k100 | 0 | 200 | 40.0 | [35.0, 45.0] | 5.0 | 4.0 | 250 |"),
        "{}",
        rows[0]
    );
    assert!(rows[1].contains("| 0.012 | 1.23 / 40 |"), "McNemar p and the k' mix: {}", rows[1]);
    assert!(rows[1].contains("| 9.5 | - |"), "no steps to success is a dash: {}", rows[1]);

    let readme = dir.join("README.md");
    std::fs::write(&readme, "# Results\nintro\n<!-- table -->\nold rows\n<!-- /table -->\nafter\n").unwrap();
    let args = host_harness::commands::eval::TableArgs {
        results: dir.clone(),
        out: Some(readme.clone()),
        allow_mixed_numerics: false,
        readme: None,
        latency: None,
    };
    host_harness::commands::eval::table(&args).unwrap();
    let text = std::fs::read_to_string(&readme).unwrap();
    assert!(text.starts_with("# Results\nintro\n<!-- table -->\n| task |"), "{text}");
    assert!(text.ends_with("<!-- /table -->\nafter\n") && !text.contains("old rows"), "{text}");
    // A file without the markers is refused and left as it was.
    let notes = dir.join("notes.md");
    std::fs::write(&notes, "my notes\n").unwrap();
    let args = host_harness::commands::eval::TableArgs {
        results: dir.clone(),
        out: Some(notes.clone()),
        allow_mixed_numerics: false,
        readme: None,
        latency: None,
    };
    let err = host_harness::commands::eval::table(&args).unwrap_err().to_string();
    assert!(err.contains("markers"), "{err}");
    assert_eq!(std::fs::read_to_string(&notes).unwrap(), "my notes\n");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_committed_results_tables_are_the_ones_their_eval_files_give() {
    // `table --out` rewrites these; a row added to an eval file without
    // regenerating results/README.md once left the chosen selector out.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for results in ["results", "results/history/aten"] {
        let readme_path = root.join(results).join("README.md");
        let readme = std::fs::read_to_string(&readme_path).unwrap();
        let (start, end) = host_harness::eval::table::MARKERS;
        let committed = readme
            .split_once(start)
            .and_then(|(_, rest)| rest.split_once(end))
            .map(|(table, _)| table.trim_start_matches('\n'))
            .unwrap_or_else(|| panic!("{results}/README.md has no table markers"));
        let files = host_harness::commands::eval::eval_files(&root.join(results)).unwrap();
        let regenerated = host_harness::eval::table::markdown(&files, false).unwrap();
        assert!(
            committed == regenerated,
            "{results}/README.md's table is stale: run `host-harness table --results {results} --out \
             {results}/README.md` and commit it (its first differing line: {:?})",
            committed.lines().zip(regenerated.lines()).find(|(a, b)| a != b)
        );
    }
}

#[test]
fn resumed_and_sharded_runs_fill_in_the_missing_seeds_only() {
    use host_harness::act::policy::CheckpointConfig;
    use host_harness::commands::eval::{eval, merge, EvalArgs, MergeArgs};
    use host_harness::policy::SelectorSite;
    let (policy, _) = setup();
    let dir = std::env::temp_dir().join(format!("eval-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let act = dir.join("act");
    policy.save(&act, &CheckpointConfig::new(policy.config().clone(), Normalization::identity())).unwrap();
    let out = dir.join("eval.json");
    let args_for = |act: &std::path::Path, out: &std::path::Path, episodes: usize, extra: &[&str]| {
        let mut argv = vec![
            "eval".to_string(),
            "--task=sim_transfer_cube_scripted".into(),
            format!("--act={}", act.display()),
            "--policies=fixed_k100".into(),
            format!("--episodes={episodes}"),
            "--seed-start=100040".into(),
            format!("--out={}", out.display()),
        ];
        argv.extend(extra.iter().map(|s| s.to_string()));
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            eval: EvalArgs,
        }
        let cli: Cli = clap::Parser::try_parse_from(argv).unwrap();
        assert_eq!(cli.eval.executor, SelectorSite::Host);
        cli.eval
    };
    let args = |episodes: usize, extra: &[&str]| args_for(&act, &out, episodes, extra);
    let seeds = |doc: &EvalDoc| -> Vec<u64> { doc.policies["fixed_k100"].per_episode.iter().map(|e| e.seed).collect() };
    let read = |path: &std::path::Path| EvalDoc::load(path).unwrap();

    // Two shards write their own files; merge combines them.
    eval(&args(3, &["--shard=1/2"]), ActKernels::DEFAULT).unwrap();
    let shard1 = dir.join("eval.shard-1-of-2.json");
    assert_eq!(seeds(&read(&shard1)), vec![100041]);
    let shard0 = dir.join("eval.shard-0-of-2.json");
    let merge_args = |shards: Vec<std::path::PathBuf>| MergeArgs {
        shards,
        out: out.clone(),
        replace: false,
        allow_mixed_numerics: false,
        allow_mixed_acts: false,
    };
    let err = merge(&merge_args(vec![shard1.clone()])).unwrap_err().to_string();
    assert!(err.contains("missing"), "a merge without every shard is refused: {err}");
    eval(&args(3, &["--shard=0/2"]), ActKernels::DEFAULT).unwrap();
    let err = merge(&merge_args(vec![shard1.clone(), shard1.clone()])).unwrap_err().to_string();
    assert!(err.contains("twice"), "{err}");
    merge(&merge_args(vec![shard0.clone(), shard1.clone()])).unwrap();
    let sharded = read(&out);
    assert_eq!(seeds(&sharded), vec![100040, 100041, 100042], "the shards' episodes are merged by seed");
    assert!(sharded.shard.is_none() && sharded.policies["fixed_k100"].act_sha256.is_some());
    let err = merge(&merge_args(vec![shard0, shard1])).unwrap_err().to_string();
    assert!(err.contains("--replace"), "merging over a recorded policy needs --replace: {err}");

    // One process gives the same file.
    let single = dir.join("single.json");
    eval(&args_for(&act, &single, 3, &[]), ActKernels::DEFAULT).unwrap();
    assert_eq!(read(&single).to_text().unwrap(), sharded.to_text().unwrap());

    eval(&args(4, &["--resume"]), ActKernels::DEFAULT).unwrap();
    let extended = read(&out);
    assert_eq!(seeds(&extended), vec![100040, 100041, 100042, 100043]);
    let first3 = |doc: &EvalDoc| doc.policies["fixed_k100"].per_episode[..3].to_vec();
    assert_eq!(first3(&extended), first3(&sharded), "resuming must keep the recorded episodes");
    // Without --resume or --replace, recorded episodes are never replaced.
    let err = eval(&args(2, &[]), ActKernels::DEFAULT).unwrap_err().to_string();
    assert!(err.contains("already holds 4 episodes") && err.contains("--replace"), "{err}");
    assert_eq!(read(&out), extended, "a refused run leaves the file as it was");
    // A fresh run with --replace replaces the policy's episodes, and equals the pieced-together one.
    eval(&args(4, &["--replace"]), ActKernels::DEFAULT).unwrap();
    assert_eq!(read(&out).policies["fixed_k100"], extended.policies["fixed_k100"]);
    eval(&args(2, &["--replace"]), ActKernels::DEFAULT).unwrap();
    assert_eq!(seeds(&read(&out)), vec![100040, 100041], "with --replace the new episodes replace the old");

    // Resuming with other ACT weights is refused: the recorded hash differs.
    tch::manual_seed(99);
    let other = ActPolicy::new(policy.config(), Normalization::identity(), tch::Device::Cpu).unwrap();
    let other_dir = dir.join("other-act");
    other.save(&other_dir, &CheckpointConfig::new(other.config().clone(), Normalization::identity())).unwrap();
    let err = eval(&args_for(&other_dir, &out, 3, &["--resume"]), ActKernels::DEFAULT).unwrap_err().to_string();
    assert!(err.contains("other weights"), "{err}");
    assert!(!dir.join("eval.json.lock").exists(), "no lock file is left beside the output");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A row recorded with a shipped selector image before its rewrite as
/// version 4 (the manifest's `rewrites`) resumes as the same weights: a
/// complete row is a no-op and the file is left byte for byte. A row of
/// any other image is still refused.
#[test]
fn a_row_of_a_shipped_image_before_its_rewrite_resumes_as_the_same_weights() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let image = "weights/selector/sim_transfer_cube_scripted.f32.ksel";
    let rewrites = host_harness::weights::rewrites(&root.join("weights")).unwrap();
    let earlier = &rewrites[image.strip_prefix("weights/").unwrap()].from_sha256;
    let committed = std::fs::read(root.join("results/sim_transfer_cube_scripted/eval.json")).unwrap();
    let dir = std::env::temp_dir().join(format!("eval-rewrite-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("eval.json");
    std::fs::write(&out, &committed).unwrap();
    assert_eq!(EvalDoc::load(&out).unwrap().policies["adaptive_f32"].selector_sha256.as_ref(), Some(earlier));
    let resume = || {
        std::process::Command::new(env!("CARGO_BIN_EXE_host-harness"))
            .current_dir(&root)
            .args(["eval", "--task", "sim_transfer_cube_scripted", "--episodes", "200", "--seed-start", "100000"])
            .arg(format!("--policies=adaptive_f32={image}"))
            .arg(format!("--out={}", out.display()))
            .arg("--resume")
            .output()
            .unwrap()
    };
    let run = resume();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("adaptive_f32: 200 episodes recorded, 0 to run"), "{stdout}");
    assert_eq!(std::fs::read(&out).unwrap(), committed, "a no-op resume leaves the file");

    let text = String::from_utf8(committed).unwrap().replace(earlier.as_str(), &"ab".repeat(32));
    std::fs::write(&out, text).unwrap();
    let run = resume();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && stderr.contains("was recorded with other weights"), "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `upgrade-image` turns the shipped image as it was before version 4 back
/// into the shipped file, byte for byte, from the task and the shipped ACT.
#[test]
fn upgrade_image_rewrites_the_earlier_shipped_image_into_the_shipped_one() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let shipped = std::fs::read(root.join("weights/selector/sim_transfer_cube_human.te.q8.ksel")).unwrap();
    let dir = std::env::temp_dir().join(format!("upgrade-image-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let old = dir.join("old.ksel");
    std::fs::write(&old, selector_core::encode::with_provenance(&shipped, None).unwrap().as_bytes()).unwrap();
    let out = dir.join("new.ksel");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_host-harness"))
        .current_dir(&root)
        .args(["upgrade-image", "--task", "sim_transfer_cube_human"])
        .arg(format!("--image={}", old.display()))
        .arg(format!("--out={}", out.display()))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("(version 3,") && stdout.contains("-> "), "{stdout}");
    assert_eq!(std::fs::read(&out).unwrap(), shipped);
    std::fs::remove_dir_all(&dir).unwrap();
}
