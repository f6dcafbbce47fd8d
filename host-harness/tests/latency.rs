//! Latency in the one episode loop: a query issued at step t reads the
//! observation at t, its chunk arrives at t + d aligned to absolute time
//! (its first d rows are never run), the robot runs what it has or holds its
//! last target meanwhile (a starved step), and each rule requests d steps
//! before its actions run out, one query in flight.

use host_harness::act::config::Preset;
use host_harness::act::policy::{ActPolicy, Normalization};
use host_harness::execution::ChunkStream;
use host_harness::policy::chunk_loop::ChunkRunner;
use host_harness::policy::episode::Episode;
use host_harness::policy::{run_episode, EpisodeRecord, Policy, Setup};
use host_harness::sim::env::{AlohaEnv, EarlyTermination, EnvConfig, RenderSettings};
use host_harness::sim::task::Task;
use selector_core::chunk::ensemble::ACT_DECAY;
use selector_core::Execution;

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

fn episode(act: &ActPolicy, env: &mut AlohaEnv, name: &str, d: usize) -> EpisodeRecord {
    let setup = Setup::rules(100, ACT_DECAY).with_latency(d);
    run_episode(act, env, 7, &mut Policy::parse(name).unwrap().build(&setup).unwrap()).unwrap()
}

/// FNV-1a over the f32 bits of `targets`, as episodes hash what they run.
fn hash(targets: &[[f32; 14]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in targets.iter().flatten().flat_map(|v| v.to_bits().to_le_bytes()) {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    h
}

#[test]
fn a_late_chunk_runs_from_its_arrival_and_the_robot_holds_until_then() {
    let (_, mut env) = setup();
    env.reset(3).unwrap();
    let start = env.observation().qpos.map(|v| v as f32);
    let mut ep = Episode::new(3);
    let mut runner = ChunkRunner::new(ChunkStream::exact(Execution::Plain, ACT_DECAY).unwrap()).with_latency(3);
    runner.start_episode();
    // In flight: nothing buffered, the robot holds where it starts.
    assert!(!runner.run_in_flight(&mut env, &mut ep, 3).unwrap().over);
    let chunk: Vec<[f32; 14]> = (0..100).map(|i| [0.001 * i as f32; 14]).collect();
    runner.push_from(0, &chunk).unwrap();
    runner.run_unrecorded(&mut env, &mut ep, 5).unwrap();
    assert_eq!(ep.record.starved_steps, 3);
    // Rows 0..3 were past when the chunk arrived; rows 3..8 ran.
    let ran: Vec<[f32; 14]> = [start; 3].into_iter().chain(chunk[3..8].iter().copied()).collect();
    assert_eq!(ep.record.targets_hash, hash(&ran));
}

#[test]
fn rules_request_ahead_by_the_latency_with_one_query_in_flight() {
    let (act, mut env) = setup();
    // fixed_k30 at d = 5: requests at steps 0, 30, 60, 90; only the first chunk is waited for.
    let k30 = episode(&act, &mut env, "fixed_k30", 5);
    assert_eq!((k30.steps, k30.queries, k30.starved_steps, k30.late_choices), (STEPS, 4, 5, 0));
    // fixed_k100 at d = 5: a chunk holds 95 actions from its arrival, so each wait is starved.
    let k100 = episode(&act, &mut env, "fixed_k100", 5);
    assert_eq!((k100.queries, k100.starved_steps), (2, 10));
    // Temporal ensembling: a query on each arrival, every d steps.
    let te = episode(&act, &mut env, "temporal_ensemble", 4);
    assert_eq!((te.queries, te.starved_steps), (STEPS / 4, 4));
    assert_eq!(te.late_choices, te.ks.len(), "k' = 1 < d is late at every decision");
    // Plain k' = 1 under latency runs on in its chunk until the next arrives.
    let k1 = episode(&act, &mut env, "fixed_k1", 4);
    assert_eq!((k1.queries, k1.starved_steps), (STEPS / 4, 4));
    // The stale trigger runs under latency too: N = 50 leaves room for d.
    for name in ["stale_cut_0.05_k50_te", "fixed_k20_te"] {
        let e = episode(&act, &mut env, name, 3);
        assert_eq!(e.steps, STEPS, "{name}");
        assert_eq!(e.starved_steps, 3, "{name}: only the first chunk is waited for");
    }
    // A cut that does not fire asks for the whole chunk: each wait is then starved.
    let cut = episode(&act, &mut env, "speed_cut_0.5", 3);
    assert_eq!(cut.starved_steps, 3 * cut.queries, "{cut:?}");
}

#[test]
fn latency_zero_is_the_world_that_stops() {
    let (act, mut env) = setup();
    for name in ["fixed_k30", "fixed_k10_te", "temporal_ensemble", "stale_cut_0.05_k50_te"] {
        let stops = run_episode(
            &act,
            &mut env,
            7,
            &mut Policy::parse(name).unwrap().build(&Setup::rules(100, ACT_DECAY)).unwrap(),
        )
        .unwrap();
        let zero = episode(&act, &mut env, name, 0);
        assert_eq!(zero, stops, "{name}");
        assert_eq!((zero.starved_steps, zero.late_choices), (0, 0));
        assert!(!serde_json::to_string(&zero).unwrap().contains("starved"), "d = 0 files are unchanged");
    }
    // Policies whose runners do not request ahead yet say so.
    let setup = Setup::rules(100, ACT_DECAY).with_latency(2);
    let err = format!("{:#}", Policy::parse("oracle_k50_te").unwrap().build(&setup).err().unwrap());
    assert!(err.contains("runs only at --latency-steps 0 for now"), "{err}");
}

#[test]
fn lerobot_async_requests_on_its_queue_and_at_g_0_is_vanilla_act() {
    let (act, mut env) = setup();
    for d in [0, 5] {
        let vanilla = episode(&act, &mut env, "fixed_k100", d);
        let sync = episode(&act, &mut env, "lerobot_async_0", d);
        assert_eq!((sync.targets_hash, sync.queries, sync.starved_steps), (vanilla.targets_hash, 2, 2 * d), "d = {d}");
    }
    // g = 0.5 at d = 0: a request whenever half a chunk is left, at steps 0, 50 and 100.
    let half = episode(&act, &mut env, "lerobot_async_0.5", 0);
    assert_eq!((half.queries, half.starved_steps, half.ks.clone()), (3, 0, vec![50, 50, 20]));
    // Under latency the queue refills before it runs dry: only the first chunk is waited for.
    let late = episode(&act, &mut env, "lerobot_async_0.5", 10);
    assert_eq!(late.starved_steps, 10);
    assert_eq!(late.steps, STEPS);
}

#[test]
fn the_latency_table_times_a_preset_on_each_link() {
    use host_harness::act::kernels::ActKernels;
    use host_harness::act::latency::{markdown, measure, steps_of, LINKS};
    let rows = measure(&["smoke".to_string()], &[ActKernels::Onednn], 3).unwrap();
    assert_eq!(rows.len(), LINKS.len());
    for (row, link) in rows.iter().zip(LINKS) {
        let forward = row.forward_ms.unwrap();
        assert!(forward > 0.0 && row.link_ms > 0.0, "{row:?}");
        assert_eq!(row.latency_steps, Some(steps_of(forward + row.link_ms)));
        assert_eq!(row.link, link.name);
    }
    // The slower link never arrives sooner.
    assert!(rows[0].link_ms > rows[1].link_ms && rows[1].link_ms > rows[2].link_ms);
    assert!(markdown(&rows).contains("| smoke | onednn |"));
}

/// 16-bit targets shrink the chunk frame by about 2 bytes a target, and
/// neither encoding gives the f32 targets back bit for bit, so neither is kept.
#[test]
fn sixteen_bit_targets_save_link_time_but_are_not_exact() {
    use host_harness::act::latency::{encodings16, markdown16};
    let rows = encodings16(&["smoke".to_string()]).unwrap();
    assert_eq!(rows.iter().map(|r| r.encoding).collect::<Vec<_>>(), ["f16", "q16"]);
    for r in &rows {
        let saved = r.f32_frame_bytes - r.frame_bytes;
        assert!(saved + 64 >= 2 * r.targets && saved <= 2 * r.targets + 64, "{r:?}");
        assert!(r.changed > 0 && r.max_error > 0.0, "{r:?}");
    }
    assert!(markdown16(&rows).contains("no: not exact to f32"));
}

/// docs/latency.md's grid is what `table --latency results/latency` gives
/// for the committed eval files, and a file whose rows ran at another d than
/// its name says is refused.
#[test]
fn the_latency_grid_in_the_docs_is_what_its_eval_files_give() {
    use host_harness::eval::latency_grid::{markdown, MARKERS};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let results = root.join("results");
    let grid = markdown(&root.join("results/latency"), &results).unwrap();
    let docs = std::fs::read_to_string(root.join("docs/latency.md")).unwrap();
    let (a, b) = (docs.find(MARKERS.0).unwrap(), docs.find(MARKERS.1).unwrap());
    assert_eq!(
        &docs[a + MARKERS.0.len() + 1..b],
        grid,
        "docs/latency.md's grid is stale: run `host-harness table --latency results/latency --out docs/latency.md`"
    );

    let scratch = std::env::temp_dir().join(format!("latency-grid-{}", std::process::id()));
    std::fs::create_dir_all(&scratch).unwrap();
    let from = root.join("results/latency/sim_transfer_cube_scripted_d6.json");
    std::fs::copy(&from, scratch.join("sim_transfer_cube_scripted_d2.json")).unwrap();
    let err = format!("{:#}", markdown(&scratch, &results).unwrap_err());
    assert!(err.contains("ran at d = 6, the file's name says d = 2"), "{err}");
    std::fs::remove_dir_all(&scratch).unwrap();
}

/// The test-seed grid (results/latency_test/README.md) is what `table
/// --latency results/latency_test` gives: its d = 0 column is the results
/// table's rows of the same seeds, of the policies the folder runs.
#[test]
fn the_test_seed_latency_grid_pairs_with_the_results_table() {
    use host_harness::eval::latency_grid::{markdown, MARKERS};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let grid = markdown(&root.join("results/latency_test"), &root.join("results")).unwrap();
    assert!(grid.contains("d = 0: 200 from 100000 (the results table's rows)"), "{grid}");
    assert!(grid.contains("| d = 0 | d = 6 |"), "{grid}");
    // The chosen policy of each task pairs with its d = 0 row.
    for row in ["| adaptive_f32 | 168/200", "| adaptive_te_distill | 124/200", "| stale_cut_0.2_k70_te | 200/200"] {
        assert!(grid.contains(row), "{row}: {grid}");
    }
    let readme = std::fs::read_to_string(root.join("results/latency_test/README.md")).unwrap();
    let (a, b) = (readme.find(MARKERS.0).unwrap(), readme.find(MARKERS.1).unwrap());
    assert_eq!(
        &readme[a + MARKERS.0.len() + 1..b],
        grid,
        "results/latency_test/README.md is stale: run `host-harness table --latency results/latency_test --out \
         results/latency_test/README.md`"
    );
}

/// `plot --latency` draws a Pareto figure for every grid file and one
/// success-against-d figure per task.
#[test]
fn the_latency_figures_cover_every_task_and_d() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = std::env::temp_dir().join(format!("latency-plots-{}", std::process::id()));
    let out = guarded_io::Output::folder(&dir).replace(true).open().unwrap();
    let written = host_harness::eval::plots::write_latency(&root.join("results/latency"), &out).unwrap();
    let names: Vec<String> = written.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert!(names.contains(&"success_vs_d_sim_insertion_scripted.png".to_string()), "{names:?}");
    assert!(names.contains(&"pareto_sim_transfer_cube_human_d20.png".to_string()), "{names:?}");
    assert_eq!(names.iter().filter(|n| n.starts_with("success_vs_d_")).count(), 4);
    assert!(written.iter().all(|p| std::fs::metadata(p).unwrap().len() > 10_000), "an empty figure");
    drop(out);
    std::fs::remove_dir_all(&dir).unwrap();
}
