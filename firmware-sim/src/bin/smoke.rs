//! Smoke image: runs one selector-core computation on the Cortex-M4F and
//! reports it over semihosting.
//!
//! Today it boots, runs one selector-core computation and reports it over
//! semihosting: `smoke reward_total_bits=0x........`, then exits QEMU with
//! success. (`panic-probe` is the binary that checks the panic path.)
#![no_std]
#![no_main]

use firmware_sim::semihosting;

use cortex_m_rt::entry;
use selector_core::reward::{paper_reward, ChunkOutcome, RewardConfig};

/// The smoke computation: the paper's reward for a fixed chunk, whose bits the
/// host recomputes and compares.
fn smoke_reward() -> Result<f32, selector_core::Error> {
    let mut stages = [0u8; 50];
    for (i, s) in stages.iter_mut().enumerate() {
        *s = (i / 12) as u8; // 0,0,..,1,..,2,..,3,..,4,4
    }
    let outcome = ChunkOutcome { stage_rewards: &stages, k: 50, k_min: 1, k_max: 100, succeeded_before: false };
    paper_reward(&RewardConfig::default(), &outcome).map(|t| t.total)
}

#[entry]
fn main() -> ! {
    match smoke_reward() {
        Ok(total) => {
            semihosting::println(format_args!("smoke reward_total_bits={:#010x}", total.to_bits()));
            semihosting::exit(true)
        }
        Err(e) => {
            semihosting::println(format_args!("smoke error: {e}"));
            semihosting::exit(false)
        }
    }
}
