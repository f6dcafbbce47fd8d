//! PPO and the selector's export, without MuJoCo: GAE at hand-computed values,
//! a contextual bandit where the best k' depends on the input, and export
//! followed by selector-core decode reproducing the tch actor's logits.

use host_harness::selector::export::{export_f32, export_q8, selector_params};
use host_harness::selector::network::{SelectorConfig, SelectorNet};
use host_harness::selector::ppo::{gae, optimizer, update, PpoConfig, Trajectory, Transition};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selector_core::Model;
use tch::{nn, Device, Tensor};

/// Torch's generator is global: the tests that seed it take turns, so that
/// each sees the weights its seed gives.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn step(reward: f32, value: f32, discount: f32, done: bool) -> Transition {
    Transition { features: vec![0.0], action: 0, log_prob: 0.0, value, reward, discount, done }
}

#[test]
fn gae_matches_hand_computed_values() {
    // Three decisions, gamma = 0.9, lambda = 0.5, bootstrap V = 2 after the last.
    // delta_2 = 1 + 0.9*2 - 0.5 = 2.3;           A_2 = 2.3
    // delta_1 = 0 + 0.9*0.5 - 1.0 = -0.55;       A_1 = -0.55 + 0.45*2.3 = 0.485
    // delta_0 = 2 + 0.9*1.0 - 1.5 = 1.4;         A_0 = 1.4 + 0.45*0.485 = 1.61825
    let traj = Trajectory {
        steps: vec![step(2.0, 1.5, 0.9, false), step(0.0, 1.0, 0.9, false), step(1.0, 0.5, 0.9, false)],
        last_value: 2.0,
    };
    let (adv, ret) = gae(&traj, 0.5);
    let want = [1.61825f32, 0.485, 2.3];
    for (a, w) in adv.iter().zip(want) {
        assert!((a - w).abs() < 1e-6, "{adv:?}");
    }
    assert!((ret[0] - (1.61825 + 1.5)).abs() < 1e-6);

    // A terminal step ignores the bootstrap; a semi-Markov discount (gamma^k') is per step.
    let traj = Trajectory { steps: vec![step(1.0, 0.0, 0.5, false), step(3.0, 1.0, 0.25, true)], last_value: 100.0 };
    let (adv, _) = gae(&traj, 1.0);
    // A_1 = 3 - 1 = 2; A_0 = 1 + 0.5*1 - 0 + 0.5*1*2 = 2.5
    assert!((adv[1] - 2.0).abs() < 1e-6 && (adv[0] - 2.5).abs() < 1e-6, "{adv:?}");
}

fn small_config(d: usize) -> SelectorConfig {
    SelectorConfig {
        input_dim: d,
        hidden_dim: 32,
        candidates: vec![1, 50, 100],
        chunk_len: 100,
        dropout: 0.0,
        execution: Default::default(),
        chunk_features: false,
    }
}

/// One-step episodes: the best candidate is index 0 when x[0] > 0.5, index 2
/// when x[0] < -0.5, and index 1 otherwise. Reward 1 for the best, 0 else.
fn best(x: &[f32]) -> i64 {
    if x[0] > 0.5 {
        0
    } else if x[0] < -0.5 {
        2
    } else {
        1
    }
}

#[test]
fn ppo_learns_an_input_dependent_choice() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(0);
    let d = 6;
    let vs = nn::VarStore::new(Device::Cpu);
    let net = SelectorNet::new(&vs.root(), small_config(d)).unwrap();
    let cfg = PpoConfig { learning_rate: 3e-3, ..Default::default() };
    let mut opt = optimizer(&vs, &cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let sample = |rng: &mut ChaCha8Rng| -> Vec<f32> { (0..d).map(|_| rng.gen_range(-1.5f32..1.5)).collect() };
    let accuracy = |net: &SelectorNet, rng: &mut ChaCha8Rng| -> f64 {
        let xs: Vec<Vec<f32>> = (0..500).map(|_| sample(rng)).collect();
        let x = Tensor::from_slice(&xs.concat()).reshape([500, d as i64]);
        let chosen = Vec::<i64>::try_from(net.logits(&x, false).argmax(-1, false)).unwrap();
        chosen.iter().zip(&xs).filter(|(c, x)| **c == best(x)).count() as f64 / 500.0
    };
    let before = accuracy(&net, &mut rng);
    for iteration in 0..60 {
        let xs: Vec<Vec<f32>> = (0..256).map(|_| sample(&mut rng)).collect();
        let x = Tensor::from_slice(&xs.concat()).reshape([256, d as i64]);
        let (actions, log_probs, values) = net.act(&x);
        let (actions, log_probs, values) = (
            Vec::<i64>::try_from(actions).unwrap(),
            Vec::<f32>::try_from(log_probs).unwrap(),
            Vec::<f32>::try_from(values).unwrap(),
        );
        let trajectories: Vec<Trajectory> = xs
            .into_iter()
            .enumerate()
            .map(|(i, features)| {
                let reward = if actions[i] == best(&features) { 1.0 } else { 0.0 };
                let steps = vec![Transition {
                    features,
                    action: actions[i],
                    log_prob: log_probs[i],
                    value: values[i],
                    reward,
                    discount: 0.99,
                    done: true,
                }];
                Trajectory { steps, last_value: 0.0 }
            })
            .collect();
        let stats = update(&net, &mut opt, &trajectories, &cfg, iteration);
        assert!(stats.approx_kl.is_finite() && stats.entropy.is_finite());
        assert!(
            stats.first_ratio_error < 1e-6,
            "iteration {iteration}: first ratio off by {}",
            stats.first_ratio_error
        );
    }
    let after = accuracy(&net, &mut rng);
    println!("bandit accuracy {before:.3} -> {after:.3}");
    assert!(after > 0.9, "PPO reached only {after} (from {before})");
}

/// With dropout in the network, the update still recomputes exactly the
/// log-probabilities the rollout sampled: the first ratio is 1.
#[test]
fn the_first_ratio_is_one_with_dropout_in_the_network() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(5);
    let d = 6;
    let vs = nn::VarStore::new(Device::Cpu);
    let net = SelectorNet::new(&vs.root(), SelectorConfig { dropout: 0.3, ..small_config(d) }).unwrap();
    let cfg = PpoConfig::default();
    assert_eq!(cfg.adam_eps, 1e-5, "CleanRL's Adam epsilon");
    let mut opt = optimizer(&vs, &cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let xs: Vec<Vec<f32>> = (0..64).map(|_| (0..d).map(|_| rng.gen_range(-1.0f32..1.0)).collect()).collect();
    let x = Tensor::from_slice(&xs.concat()).reshape([64, d as i64]);
    let (actions, log_probs, values) = net.act(&x);
    let (actions, log_probs, values) = (
        Vec::<i64>::try_from(actions).unwrap(),
        Vec::<f32>::try_from(log_probs).unwrap(),
        Vec::<f32>::try_from(values).unwrap(),
    );
    let trajectories: Vec<Trajectory> = xs
        .into_iter()
        .enumerate()
        .map(|(i, features)| Trajectory {
            steps: vec![Transition {
                features,
                action: actions[i],
                log_prob: log_probs[i],
                value: values[i],
                reward: (i % 2) as f32,
                discount: 0.99,
                done: true,
            }],
            last_value: 0.0,
        })
        .collect();
    let stats = update(&net, &mut opt, &trajectories, &cfg, 0);
    assert!(stats.first_ratio_error < 1e-6, "the first ratio is off by {}", stats.first_ratio_error);
}

#[test]
fn exported_images_reproduce_the_actor() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(3);
    let d = 24;
    let vs = nn::VarStore::new(Device::Cpu);
    let mut net = SelectorNet::new(&vs.root(), SelectorConfig { dropout: 0.1, ..small_config(d) }).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mean: Vec<f32> = (0..d).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let std: Vec<f32> = (0..d).map(|_| rng.gen_range(0.5..2.0)).collect();
    net.set_normalization(&mean, &std).unwrap();
    // Give the head real weights (its init gain is 0.01, so logits would be tiny).
    tch::no_grad(|| {
        for (w, _) in net.actor_layers() {
            let mut w = w;
            w.copy_(&(Tensor::randn(w.size(), (tch::Kind::Float, Device::Cpu)) * 0.5));
        }
    });
    let xs: Vec<Vec<f32>> =
        (0..300).map(|_| (0..d).map(|i| mean[i] + std[i] * rng.gen_range(-2.0f32..2.0)).collect()).collect();
    let x = Tensor::from_slice(&xs.concat()).reshape([300, d as i64]);
    let want = Vec::<f32>::try_from(net.logits(&x, false).flatten(0, -1)).unwrap();

    let image = export_f32(&net, None).unwrap();
    let model = Model::<64, 64>::decode(image.as_bytes()).unwrap();
    let mut scratch = Box::new(selector_core::Scratch::<64, 64>::new());
    let (mut worst, mut same_k) = (0f32, 0usize);
    for (i, xi) in xs.iter().enumerate() {
        let got = model.logits(xi, &mut scratch).unwrap();
        let w = &want[i * 3..(i + 1) * 3];
        for (g, w) in got.iter().zip(w) {
            worst = worst.max((g - w).abs() / w.abs().max(1.0));
        }
        let argmax_t = (0..3).fold(0, |b, j| if w[j] > w[b] { j } else { b });
        if selector_core::decision::argmax(&got) == argmax_t {
            same_k += 1;
        }
    }
    println!("export f32: max relative logit error {worst:e}, same k' {same_k}/300");
    // tch (BLAS) and selector-core (one fixed order) sum in different orders:
    // measured 1.03e-5 on these weights; a wrong export is off by far more.
    assert!(worst < 5e-5, "{worst}");
    assert!(same_k >= 299);

    // q8, calibrated on the same features, agrees on the greedy choice.
    let q8 = export_q8(&net, &xs, None).unwrap();
    let qmodel = Model::<64, 64>::decode(q8.as_bytes()).unwrap();
    let agree = xs
        .iter()
        .filter(|xi| qmodel.select(xi, &mut scratch).unwrap().index == model.select(xi, &mut scratch).unwrap().index)
        .count();
    println!("export q8: agrees with f32 on {agree}/300");
    assert!(agree >= 297);
    assert_eq!(selector_params(&net, None).unwrap().layers[0].in_dim, d);
}

#[test]
fn selector_presets_parse_and_bad_ones_are_rejected() {
    use host_harness::selector::preset::SelectorPreset;
    let smoke = SelectorPreset::load("smoke").unwrap();
    let cpu = SelectorPreset::load("cpu").unwrap();
    let paper = SelectorPreset::load("paper").unwrap();
    assert_eq!(
        (paper.iterations, paper.episodes_per_iteration, paper.hidden_dim),
        (200, 50, 512),
        "the paper's schedule"
    );
    assert!(smoke.iterations * smoke.episodes_per_iteration < cpu.iterations * cpu.episodes_per_iteration);
    let dir = std::env::temp_dir().join(format!("selector-preset-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let write = |name: &str, text: &str| {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path.display().to_string()
    };
    let base = "iterations = 2\nepisodes_per_iteration = 4\nnum_envs = 2\nhidden_dim = 32\nwarmup_episodes = 2\n";
    assert!(SelectorPreset::load(&write("ok.toml", base)).is_ok());
    let unknown =
        format!("{:#}", SelectorPreset::load(&write("unknown.toml", &format!("{base}lr = 3\n"))).unwrap_err());
    assert!(unknown.contains("lr"), "{unknown}");
    let zero = format!(
        "{:#}",
        SelectorPreset::load(&write("zero.toml", &base.replace("num_envs = 2", "num_envs = 0"))).unwrap_err()
    );
    assert!(zero.contains("num_envs must be positive"), "{zero}");
    let missing = format!("{:#}", SelectorPreset::load("no-such-preset").unwrap_err());
    assert!(missing.contains("no-such-preset"), "{missing}");
}
