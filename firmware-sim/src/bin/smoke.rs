//! Smoke image: runs selector-core on the Cortex-M4F and reports over the
//! semihosting console, then exits QEMU with success:
//!
//! * `smoke reward_total_bits=0x........`: the paper's reward for a fixed
//!   chunk, whose bits the host recomputes and compares;
//! * `smoke size_check=...`: the error for an image header whose payload
//!   would not fit a 32-bit address space (D = H = 65535, f32: 51 GB), read
//!   with no caller limits. This is the target where `usize` is 32 bits: the
//!   answer must be "size overflow", never a wrapped length.
//!
//! (`panic-probe` is the binary that checks the panic path.)
#![no_std]
#![no_main]

use firmware_sim::semihosting;

use cortex_m_rt::entry;
use selector_core::image::{self, HeaderBody, FORMAT_MAX_DIM, MAX_HEADER_LEN};
use selector_core::reward::{paper_reward, ChunkOutcome, RewardConfig};

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    semihosting::report_panic(info)
}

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

/// Reads the length of an image whose header asks for the format's largest
/// f32 network, with no limits from the caller.
fn size_check() -> Result<usize, selector_core::Error> {
    let mut candidates = heapless::Vec::new();
    let _ = candidates.push(100u16);
    let body = HeaderBody {
        kind: 0,
        input_dim: FORMAT_MAX_DIM,
        hidden_dim: FORMAT_MAX_DIM,
        num_candidates: 1,
        chunk_len: 100,
        candidates,
        normalization: false,
        activation_scales: [0.0; 4],
        execution: 0,
        features: 0,
        provenance: None,
    };
    let mut region = [0u8; MAX_HEADER_LEN];
    image::write_header(&body, &mut region)?;
    image::image_len(&region, usize::MAX, usize::MAX)
}

#[entry]
fn main() -> ! {
    match size_check() {
        Ok(len) => semihosting::println(format_args!("smoke size_check=accepted {len}")),
        Err(e) => semihosting::println(format_args!("smoke size_check={}", selector_core::Error::code_name(e.code()))),
    }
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
