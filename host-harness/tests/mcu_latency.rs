//! The firmware under latency (issue 44, part 3): with chunks arriving d
//! control steps after it asks, the Cortex-M4F firmware under QEMU asks
//! ahead on its own clock and streams on, and every episode equals the
//! host's loop under the same d bit for bit (targets, k' sequence, starved
//! steps, late choices), on both scenes, for fixed rules, the stale-plan
//! trigger and selectors.

use host_harness::act::config::Preset;
use host_harness::act::policy::{ActPolicy, Normalization};
use host_harness::hil::checks::write_flash;
use host_harness::hil::{Mcu, McuOptions};
use host_harness::policy::strategies::firmware::OnMcu;
use host_harness::policy::strategies::selector::OnHost;
use host_harness::policy::{run_episode, Policy, Setup, Strategy, MIN_CUT};
use host_harness::sim::env::{AlohaEnv, EarlyTermination, EnvConfig, RenderSettings};
use host_harness::sim::task::Task;
use selector_core::chunk::ensemble::ACT_DECAY;
use selector_core::link::ExecutorConfig;
use selector_core::testkit::{encode, features, random_params, Rng};
use selector_core::{Execution, FeatureSet, Kind, Profile, PAPER_CANDIDATES};

const STEPS: usize = 120;
const SEEDS: [u64; 2] = [3, 4];

fn setup(task: Task) -> (ActPolicy, AlohaEnv) {
    tch::manual_seed(11);
    let preset = Preset::load("smoke").unwrap();
    let policy = ActPolicy::new(&preset.model, Normalization::identity(), tch::Device::Cpu).unwrap();
    let render = RenderSettings::plain(preset.model.image_height as usize, preset.model.image_width as usize);
    let env = AlohaEnv::new(task, EnvConfig { episode_len: STEPS, early_termination: EarlyTermination::Never, render })
        .unwrap();
    (policy, env)
}

/// The registry's host runner of `name` under latency `d`.
fn host_rule(name: &str, d: usize) -> Box<dyn Strategy> {
    Policy::parse(name).unwrap().build(&Setup::rules(100, ACT_DECAY).with_latency(d)).unwrap()
}

/// The firmware with `image` (none: its fallback rule), configured with
/// `config`, asking ahead under latency `d`; `measured` sends the joints.
fn on_mcu(image: Option<&[u8]>, label: &str, config: ExecutorConfig, d: usize, measured: bool) -> OnMcu {
    let flash = write_flash(image, label).unwrap();
    let mut mcu = OnMcu::new(Mcu::spawn(&flash, McuOptions::default()).unwrap());
    mcu.configure(config).unwrap();
    let mcu = mcu.with_latency(d).unwrap();
    if measured {
        mcu.measured()
    } else {
        mcu
    }
}

/// Runs both seeds on the host and the MCU and checks they are one
/// episode; returns the host's.
fn same_episodes(
    what: &str,
    policy: &ActPolicy,
    env: &mut AlohaEnv,
    host: &mut dyn Strategy,
    mcu: &mut OnMcu,
) -> Vec<host_harness::policy::episode::EpisodeRecord> {
    SEEDS
        .iter()
        .map(|&seed| {
            let a = run_episode(policy, env, seed, host).unwrap();
            let b = run_episode(policy, env, seed, mcu).unwrap();
            assert_eq!(a, b, "{what}, seed {seed}: the MCU episode differs from the host's");
            a
        })
        .collect()
}

#[test]
fn fixed_rules_under_latency_on_the_mcu_match_the_host() {
    for task in [Task::TransferCube, Task::Insertion] {
        let (policy, mut env) = setup(task);
        for d in [1usize, 6] {
            // Vanilla ACT runs out of actions while the next chunk travels.
            let plain = ExecutorConfig::default();
            let mut mcu = on_mcu(None, "latency-fixed", plain, d, false);
            let eps = same_episodes(
                &format!("{task:?} fixed_k100, d {d}"),
                &policy,
                &mut env,
                &mut *host_rule("fixed_k100", d),
                &mut mcu,
            );
            assert!(eps.iter().all(|e| e.starved_steps == d * e.queries), "{task:?}, d {d}: {eps:?}");
            // Ensembled, with the request d steps before the 30 run out.
            let te = ExecutorConfig { max_k: 30, ensembled_fallback: true, ..ExecutorConfig::default() };
            let mut mcu = on_mcu(None, "latency-fixed-te", te, d, false);
            let eps = same_episodes(
                &format!("{task:?} fixed_k30_te, d {d}"),
                &policy,
                &mut env,
                &mut *host_rule("fixed_k30_te", d),
                &mut mcu,
            );
            assert!(eps.iter().all(|e| e.starved_steps == d && e.ks.iter().all(|&k| k == 30)), "{eps:?}");
        }
    }
}

/// The trigger under latency: it asks when it fires and its chunk runs on
/// until the next arrives; at threshold 0 it fires at the minimum every time.
#[test]
fn the_stale_plan_trigger_under_latency_on_the_mcu_matches_the_host() {
    let d = 4;
    for task in [Task::TransferCube, Task::Insertion] {
        let (policy, mut env) = setup(task);
        for threshold in [0.0f32, 0.02] {
            let config = ExecutorConfig {
                max_k: 50,
                stale_threshold: Some(threshold),
                stale_min_steps: MIN_CUT as u16,
                ensembled_fallback: true,
                ..ExecutorConfig::default()
            };
            let mut mcu = on_mcu(None, "latency-stale", config, d, true);
            let mut host = host_rule(&format!("stale_cut_{threshold}_k50_te"), d);
            let eps =
                same_episodes(&format!("{task:?} threshold {threshold}"), &policy, &mut env, &mut *host, &mut mcu);
            if threshold == 0.0 {
                let cut = eps[0].ks[..eps[0].ks.len() - 1].iter().all(|&k| k as usize == MIN_CUT + d);
                assert!(cut, "every chunk cut at the minimum, plus d from the arrival: {:?}", eps[0].ks);
            }
        }
    }
}

/// Selectors under latency, plain and ensembled, with the paper's
/// candidates: k' = 1 < d is a late choice (the ensembled image always
/// picks it), and the host and the MCU count it alike.
#[test]
fn selectors_under_latency_on_the_mcu_match_the_host() {
    let d = 3;
    for task in [Task::TransferCube, Task::Insertion] {
        let (policy, mut env) = setup(task);
        let dim = policy.config().feature_dim() as usize;
        let mut rng = Rng(5);
        let mut late = 0;
        for execution in [Execution::Plain, Execution::Ensembled] {
            let mut params = random_params(&mut rng, dim, 32, &PAPER_CANDIDATES, 100);
            params.profile = Profile { execution, features: FeatureSet::Encoder };
            if execution == Execution::Ensembled {
                // k' = 1 < d every time, whatever ACT's numerics: late choices.
                params.layers[3].bias[0] += 1000.0;
            }
            let image = encode(&params, Kind::F32, &features(&mut rng, &params, 8));
            let mut host = OnHost::new(image.clone(), None).unwrap().with_latency(d);
            let mut mcu = on_mcu(Some(image.as_bytes()), "latency-selector", ExecutorConfig::default(), d, false);
            let eps =
                same_episodes(&format!("{task:?} {execution:?} selector"), &policy, &mut env, &mut host, &mut mcu);
            assert!(eps.iter().all(|e| e.ks.iter().all(|k| PAPER_CANDIDATES.contains(k))), "{eps:?}");
            late += eps.iter().map(|e| e.late_choices).sum::<usize>();
        }
        assert!(late > 0, "{task:?}: no selector chose k' = 1 < d, so no late choice was compared");
    }
}
