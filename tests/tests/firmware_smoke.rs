//! The firmware boots under QEMU, runs selector-core, and reports the same
//! bits the host computes on its semihosting console; a firmware panic's
//! message reaches that console and QEMU exits with failure.

use std::time::Duration;

use host_harness::hil::firmware::{elf as build, run_qemu};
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
    assert!(run.console.lines().any(|l| l.trim() == want), "expected `{want}`, firmware printed:\n{}", run.console);
    assert!(run.stdout.is_empty(), "the console must not reach QEMU's stdout (the link): {:?}", run.stdout);
}

/// On the 32-bit firmware, a header whose payload would not fit the address
/// space (D = H = 65535, f32) is a size overflow, never a wrapped length.
#[test]
fn the_firmware_reports_a_size_overflow_where_usize_is_32_bits() {
    let elf = build("smoke").unwrap_or_else(|e| panic!("{e}"));
    let run = run_qemu(&elf, &[], Duration::from_secs(60)).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(run.code, Some(0), "firmware failed: {run:?}");
    let want =
        format!("smoke size_check={}", selector_core::Error::code_name(selector_core::Error::SizeOverflow.code()));
    assert!(run.console.lines().any(|l| l.trim() == want), "expected `{want}`, firmware printed:\n{}", run.console);
}

#[test]
fn firmware_panic_exits_qemu_with_failure() {
    let elf = build("panic-probe").unwrap_or_else(|e| panic!("{e}"));
    let run = run_qemu(&elf, &[], Duration::from_secs(60)).unwrap_or_else(|e| panic!("{e}"));
    assert!(!run.timed_out, "QEMU hung instead of exiting: {run:?}");
    assert_ne!(run.code, Some(0), "a panic must not exit with success: {run:?}");
    // The message reaches the semihosting console file, not the link.
    assert!(run.console.contains("firmware panicked"), "no panic report in the console: {run:?}");
    assert!(run.console.contains("index out of bounds"), "the panic's message: {}", run.console);
    assert!(run.stdout.is_empty(), "the panic must not reach QEMU's stdout (the link): {:?}", run.stdout);
}

/// The firmware's bytes do not depend on where the clone sits: no source
/// path of this machine (the clone, cargo's home) is left in the ELF, so its
/// size is the same in every folder.
#[test]
fn the_firmware_holds_no_path_of_this_machine() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf();
    let home = std::env::var_os("CARGO_HOME")
        .map(std::path::PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| std::path::PathBuf::from(h).join(".cargo")));
    for bin in ["firmware-sim", "smoke", "panic-probe"] {
        let bytes = std::fs::read(build(bin).unwrap_or_else(|e| panic!("{e}"))).unwrap();
        for path in std::iter::once(root.clone()).chain(home.clone()) {
            let needle = path.to_string_lossy().into_owned().into_bytes();
            assert!(
                !bytes.windows(needle.len()).any(|w| w == needle.as_slice()),
                "{bin} embeds {} (build it with `cargo xtask firmware`, which remaps the paths)",
                path.display()
            );
        }
    }
}
