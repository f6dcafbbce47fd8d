//! The firmware boots under QEMU, runs selector-core, and reports the same
//! bits the host computes; a firmware panic exits QEMU with failure.

use std::time::Duration;

use host_harness::hil::firmware::{build, run_qemu};
use selector_core::reward::{paper_reward, ChunkOutcome, RewardConfig};

fn host_reward_bits() -> u32 {
    let stages: Vec<u8> = (0..50).map(|i| (i / 12) as u8).collect();
    let outcome = ChunkOutcome { stage_rewards: &stages, k: 50, k_min: 1, k_max: 100, succeeded_before: false };
    paper_reward(&RewardConfig::default(), &outcome).unwrap().total.to_bits()
}

#[test]
fn firmware_reports_the_host_reward_bit_for_bit() {
    let elf = build("smoke").unwrap_or_else(|e| panic!("{e}"));
    let run = run_qemu(&elf, &[], Duration::from_secs(60)).unwrap_or_else(|e| panic!("{e}"));
    assert!(!run.timed_out, "QEMU hung: {run:?}");
    assert_eq!(run.code, Some(0), "firmware failed: {run:?}");
    let want = format!("smoke reward_total_bits={:#010x}", host_reward_bits());
    assert!(run.stdout.lines().any(|l| l.trim() == want), "expected `{want}`, firmware printed:\n{}", run.stdout);
}

#[test]
fn firmware_panic_exits_qemu_with_failure() {
    let elf = build("panic-probe").unwrap_or_else(|e| panic!("{e}"));
    let run = run_qemu(&elf, &[], Duration::from_secs(60)).unwrap_or_else(|e| panic!("{e}"));
    assert!(!run.timed_out, "QEMU hung instead of exiting: {run:?}");
    assert_ne!(run.code, Some(0), "a panic must not exit with success: {run:?}");
    assert!(run.stdout.contains("firmware panicked"), "no panic report: {}", run.stdout);
}
