//! The paper's reward terms at hand-computed points.

use selector_core::reward::{paper_reward, semi_markov_reward, ChunkOutcome, RewardConfig, SemiMarkovConfig};
use selector_core::Error;

const EPS: f32 = 1e-6;

fn outcome(stage_rewards: &[u8], k: u16) -> ChunkOutcome<'_> {
    ChunkOutcome { stage_rewards, k, k_min: 1, k_max: 100, succeeded_before: false }
}

#[test]
fn exploration_peaks_at_71_and_has_a_floor() {
    let cfg = RewardConfig::default();
    let zeros = [0u8; 100];
    let at = |k: u16| paper_reward(&cfg, &outcome(&zeros[..k as usize], k)).unwrap().exploration;
    assert!((at(71) - 0.5).abs() < EPS);
    // 0.5 * (1 - 2 * |0.69 - 0.7|) = 0.49
    assert!((at(70) - 0.49).abs() < EPS && (at(72) - 0.49).abs() < EPS);
    // k' = 1: 1 - 2 * 0.7 = -0.4 -> floor 0.1 -> 0.05
    assert!((at(1) - 0.05).abs() < EPS);
    // k' = 100: 1 - 2 * 0.29 = 0.42 -> 0.21
    assert!((at(100) - 0.21).abs() < EPS);
    for k in 1..=100 {
        assert!(at(k) <= at(71) + EPS);
    }
}

#[test]
fn effective_switches_sides_at_p_07() {
    let cfg = RewardConfig::default();
    // p = R_raw / 400. 280 = 0.7 exactly (not > 0.7); 284 > 0.7.
    let at_threshold: Vec<u8> = [4u8; 70].into_iter().chain([0u8; 30]).collect();
    let above: Vec<u8> = [4u8; 71].into_iter().chain([0u8; 29]).collect();
    let t = paper_reward(&cfg, &outcome(&at_threshold, 100)).unwrap();
    assert!((t.progress_ratio - 0.7).abs() < EPS);
    // Not above: 1 - (100 - 100)/99 = 1.
    assert!((t.effective - 1.0).abs() < EPS);
    let t = paper_reward(&cfg, &outcome(&above, 100)).unwrap();
    assert!((t.progress_ratio - 0.71).abs() < EPS);
    // Above: (100 - 100)/99 = 0.
    assert!(t.effective.abs() < EPS);
    // Low progress, k' = 1: 1 - (1 - 100)/99 = 2.
    let t = paper_reward(&cfg, &outcome(&[0], 1)).unwrap();
    assert!((t.effective - 2.0).abs() < EPS);
    // k' = 50, low progress: 1 - (50 - 100)/99 = 1.50505...
    let t = paper_reward(&cfg, &outcome(&[1; 50], 50)).unwrap();
    assert!((t.effective - (1.0 + 50.0 / 99.0)).abs() < EPS);
}

#[test]
fn progress_is_normalised_by_k_not_k_prime() {
    let cfg = RewardConfig::default();
    // 30 steps at stage 2: R_raw = 60, p = 60 / 400 = 0.15, R_progress = 0.45.
    let t = paper_reward(&cfg, &outcome(&[2; 30], 30)).unwrap();
    assert_eq!(t.raw, 60.0);
    assert!((t.progress_ratio - 0.15).abs() < EPS);
    assert!((t.progress - 0.45).abs() < EPS);
    assert!((t.efficiency - 0.30).abs() < EPS);
}

#[test]
fn success_only_the_first_time() {
    let cfg = RewardConfig::default();
    let stages = [3u8, 3, 4, 4];
    let first = paper_reward(&cfg, &outcome(&stages, 30)).unwrap();
    assert_eq!(first.success, 10.0);
    let again = paper_reward(&cfg, &ChunkOutcome { succeeded_before: true, ..outcome(&stages, 30) }).unwrap();
    assert_eq!(again.success, 0.0);
    let none = paper_reward(&cfg, &outcome(&[3, 3, 3], 30)).unwrap();
    assert_eq!(none.success, 0.0);
}

#[test]
fn total_is_the_sum_of_terms_at_a_worked_point() {
    let cfg = RewardConfig::default();
    // k' = 50, 50 steps: 10 at 1, 20 at 2, 10 at 3, 10 at 4 -> R_raw = 10+40+30+40 = 120.
    let stages: Vec<u8> = [1u8; 10].into_iter().chain([2; 20]).chain([3; 10]).chain([4; 10]).collect();
    let t = paper_reward(&cfg, &outcome(&stages, 50)).unwrap();
    // p = 0.3; success 10; progress 0.9; efficiency 0.5;
    // exploration 0.5 * (1 - 2 * |0.49 - 0.7|) = 0.29; effective 1 + 50/99.
    let want = 10.0 + 0.9 + 0.5 + 0.29 + (1.0 + 50.0 / 99.0);
    assert!((t.success - 10.0).abs() < EPS);
    assert!((t.progress - 0.9).abs() < EPS);
    assert!((t.efficiency - 0.5).abs() < EPS);
    assert!((t.exploration - 0.29).abs() < EPS);
    assert!((t.total - want).abs() < 1e-5, "{} vs {want}", t.total);
    assert_eq!(t.total, t.success + t.progress + t.efficiency + t.exploration + t.effective);
}

#[test]
fn weights_come_from_the_config() {
    let cfg = RewardConfig { success_bonus: 1.0, progress_weight: 0.0, exploration_weight: 0.0, ..Default::default() };
    let t = paper_reward(&cfg, &outcome(&[4; 10], 10)).unwrap();
    assert_eq!(t.success, 1.0);
    assert_eq!(t.progress, 0.0);
    assert_eq!(t.exploration, 0.0);
}

#[test]
fn bad_arguments_are_errors() {
    let cfg = RewardConfig::default();
    assert_eq!(paper_reward(&cfg, &outcome(&[5], 30)), Err(Error::StageRewardOutOfRange { step: 0, value: 5 }));
    assert_eq!(paper_reward(&cfg, &outcome(&[0; 31], 30)), Err(Error::InvalidRewardArgument));
    assert_eq!(paper_reward(&cfg, &outcome(&[], 101)), Err(Error::InvalidRewardArgument));
    assert_eq!(paper_reward(&cfg, &outcome(&[], 0)), Err(Error::InvalidRewardArgument));
}

#[test]
fn semi_markov_pays_success_minus_query_cost() {
    let cfg = SemiMarkovConfig::default();
    assert!((semi_markov_reward(&cfg, &[1, 2], false).unwrap() + 0.005).abs() < EPS);
    assert!((semi_markov_reward(&cfg, &[3, 4], false).unwrap() - 0.995).abs() < EPS);
    assert!((semi_markov_reward(&cfg, &[4, 4], true).unwrap() + 0.005).abs() < EPS);
    assert!(semi_markov_reward(&cfg, &[9], false).is_err());
}

#[test]
fn stage_shaping_at_hand_computed_points() {
    use selector_core::reward::stage_shaping;
    // Best stage 1 -> 3 in a chunk with discount 0.5, weight 2: 2 * (0.5 * 0.75 - 0.25) = 0.25.
    let f = stage_shaping(4, 2.0, 1, &[1, 2, 3, 2], 0.5, false).unwrap();
    assert!((f - 0.25).abs() < EPS);
    // The best stage, not the last one: stage 3 was reached before, the chunk stays at 2.
    let f = stage_shaping(4, 1.0, 3, &[2, 2], 1.0, false).unwrap();
    assert!(f.abs() < EPS);
    // The episode ends: Phi(after) = 0, whatever was reached.
    let f = stage_shaping(4, 1.0, 2, &[4], 0.9, true).unwrap();
    assert!((f + 0.5).abs() < EPS);
    // Weight 0 turns it off.
    assert_eq!(stage_shaping(4, 0.0, 2, &[3], 0.9, false).unwrap(), 0.0);
}

#[test]
fn stage_shaping_telescopes_over_an_episode() {
    use selector_core::reward::{best_stage, stage_shaping};
    // Chunks of lengths 30, 50, 20 with gamma = 0.99 per step; the discounted
    // sum of the shaping terms is -Phi(start) = 0 for any stage sequence.
    let gamma: f32 = 0.99;
    let chunks: [&[u8]; 3] = [&[0, 1, 1], &[2, 3, 2], &[3, 4]];
    let lengths = [30, 50, 20];
    let (mut best, mut total, mut scale) = (0u8, 0.0f32, 1.0f32);
    for (i, (stages, k)) in chunks.iter().zip(lengths).enumerate() {
        let discount = gamma.powi(k);
        total += scale * stage_shaping(4, 1.0, best, stages, discount, i == 2).unwrap();
        scale *= discount;
        best = best_stage(best, stages);
    }
    assert!(total.abs() < 1e-5, "{total}");
}

#[test]
fn stage_shaping_rejects_bad_arguments() {
    use selector_core::reward::stage_shaping;
    assert_eq!(stage_shaping(4, 1.0, 5, &[], 0.9, false), Err(Error::InvalidRewardArgument));
    assert_eq!(stage_shaping(4, 1.0, 0, &[], 1.5, false), Err(Error::InvalidRewardArgument));
    assert_eq!(stage_shaping(4, f32::NAN, 0, &[], 0.9, false), Err(Error::InvalidRewardArgument));
    assert_eq!(stage_shaping(0, 1.0, 0, &[], 0.9, false), Err(Error::InvalidRewardArgument));
    assert_eq!(stage_shaping(4, 1.0, 0, &[1, 7], 0.9, false), Err(Error::StageRewardOutOfRange { step: 1, value: 7 }));
}

/// Every float field of the config is checked once, when the config is
/// validated: a NaN, an infinity or a value outside the range its equation
/// needs is an error naming the field, never a wrong or non-finite reward.
#[test]
fn a_bad_reward_config_is_an_error_naming_the_field() {
    use selector_core::reward::PaperReward;
    let base = RewardConfig::default();
    assert!(base.validate().is_ok());
    type Set = fn(&mut RewardConfig, f32);
    let fields: [(&str, Set, &[f32]); 8] = [
        ("success_bonus", |c, v| c.success_bonus = v, &[f32::NAN, f32::INFINITY, 1e7]),
        ("progress_weight", |c, v| c.progress_weight = v, &[f32::NAN, f32::NEG_INFINITY, -1e7]),
        ("progress_cap", |c, v| c.progress_cap = v, &[f32::NAN, 0.0, -1.0, f32::INFINITY]),
        ("exploration_weight", |c, v| c.exploration_weight = v, &[f32::NAN, f32::INFINITY]),
        ("exploration_center", |c, v| c.exploration_center = v, &[f32::NAN, -0.1, 1.5]),
        ("exploration_slope", |c, v| c.exploration_slope = v, &[f32::NAN, -1.0, f32::INFINITY]),
        ("exploration_floor", |c, v| c.exploration_floor = v, &[f32::NAN, -0.5, 2.0]),
        ("effective_threshold", |c, v| c.effective_threshold = v, &[f32::NAN, -0.1, 1.1]),
    ];
    let stages = [2u8; 30];
    for (field, set, values) in fields {
        for &v in values {
            let mut cfg = base;
            set(&mut cfg, v);
            let want = Err(Error::InvalidRewardConfig { field });
            assert_eq!(cfg.validate(), want, "{field} = {v}");
            assert_eq!(paper_reward(&cfg, &outcome(&stages, 30)).map(|_| ()), want, "{field} = {v}");
            assert_eq!(PaperReward::new(cfg).map(|_| ()), want, "{field} = {v}");
        }
    }
    for (field, cfg) in [
        ("chunk_len", RewardConfig { chunk_len: 0, ..base }),
        ("max_stage_reward", RewardConfig { max_stage_reward: 0, ..base }),
    ] {
        assert_eq!(paper_reward(&cfg, &outcome(&[], 1)).map(|_| ()), Err(Error::InvalidRewardConfig { field }));
    }
}

/// A checked config gives the same bits as the free function.
#[test]
fn a_checked_config_gives_the_same_reward() {
    let cfg = RewardConfig { exploration_weight: 0.25, ..RewardConfig::default() };
    let checked = cfg.checked().unwrap();
    for k in [1u16, 30, 71, 100] {
        let stages: Vec<u8> = (0..k).map(|i| (i % 5) as u8).collect();
        let o = outcome(&stages, k);
        assert_eq!(checked.reward(&o).unwrap().total.to_bits(), paper_reward(&cfg, &o).unwrap().total.to_bits());
    }
}

/// With every field at the edge of its range and the most extreme chunk,
/// every term and the total stay finite.
#[test]
fn extreme_valid_configs_give_finite_rewards() {
    use selector_core::reward::MAX_REWARD_PARAM as M;
    let stages = vec![255u8; u16::MAX as usize];
    for sign in [1.0f32, -1.0] {
        let cfg = RewardConfig {
            max_stage_reward: 255,
            chunk_len: 1,
            success_bonus: sign * M,
            progress_weight: sign * M,
            progress_cap: M,
            exploration_weight: sign * M,
            exploration_center: 0.0,
            exploration_slope: M,
            exploration_floor: 1.0,
            effective_threshold: 0.0,
        };
        for (k, k_min, k_max) in [(u16::MAX, 1, u16::MAX), (1, 1, u16::MAX), (u16::MAX, u16::MAX, u16::MAX)] {
            let o = ChunkOutcome { stage_rewards: &stages[..k as usize], k, k_min, k_max, succeeded_before: false };
            let t = paper_reward(&cfg, &o).unwrap();
            for v in [t.raw, t.progress_ratio, t.success, t.progress, t.efficiency, t.exploration, t.effective, t.total]
            {
                assert!(v.is_finite(), "{t:?}");
            }
        }
    }
}

#[test]
fn a_bad_semi_markov_config_is_an_error() {
    let base = SemiMarkovConfig::default();
    for (field, cfg) in [
        ("query_cost", SemiMarkovConfig { query_cost: f32::NAN, ..base }),
        ("query_cost", SemiMarkovConfig { query_cost: f32::INFINITY, ..base }),
        ("success_bonus", SemiMarkovConfig { success_bonus: f32::NAN, ..base }),
        ("success_bonus", SemiMarkovConfig { success_bonus: -1e9, ..base }),
        ("max_stage_reward", SemiMarkovConfig { max_stage_reward: 0, ..base }),
    ] {
        assert_eq!(semi_markov_reward(&cfg, &[1, 2], false), Err(Error::InvalidRewardConfig { field }));
        assert_eq!(cfg.checked().map(|_| ()), Err(Error::InvalidRewardConfig { field }));
    }
    let checked = base.checked().unwrap();
    assert_eq!(checked.reward(&[4], false), semi_markov_reward(&base, &[4], false));
}
