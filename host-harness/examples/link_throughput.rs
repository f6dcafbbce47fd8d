//! How fast the QEMU link carries chunks: boots a firmware ELF with a random
//! CPU-size f32 selector, sends N chunks (768 features, K actions) and ticks
//! each to its end, and prints chunks/s, host->MCU bytes/s and the
//! retransmissions it took.
//!
//! `cargo run --release -p host-harness --example link_throughput -- ELF [N] [K]`
//!
//! K = 6 (candidates 1..6) is the bit-exactness tests' chunk; K = 100 (the
//! paper's candidates) is a real ACT chunk, as in the recorded-feature test.
// direct-writes: a scratch flash binary in the system temp dir, named by process id

use std::time::Instant;

use anyhow::{bail, Context, Result};
use host_harness::hil::checks::SHORT_CANDIDATES;
use host_harness::hil::flash::build_flash_image;
use host_harness::hil::{Mcu, McuOptions};
use selector_core::link::ACTION_DIM;
use selector_core::testkit::{encode, features, random_params, Rng};
use selector_core::{Kind, PAPER_CANDIDATES};

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let elf = args.next().context("usage: link_throughput ELF [N] [K]")?;
    let n: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(100);
    let k: u16 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(6);
    let candidates: &[u16] = match k {
        6 => &SHORT_CANDIDATES,
        100 => &PAPER_CANDIDATES,
        _ => bail!("K must be 6 or 100"),
    };
    let mut rng = Rng(0x11f);
    let params = random_params(&mut rng, 768, 256, candidates, k);
    let calibration = features(&mut rng, &params, 64);
    let image = encode(&params, Kind::F32, &calibration);
    let flash = std::env::temp_dir().join(format!("link-throughput-{}.bin", std::process::id()));
    std::fs::write(&flash, build_flash_image(elf.as_ref(), Some(image.as_bytes()))?)?;
    let mut mcu = Mcu::spawn(&flash, McuOptions::default())?;
    let actions = vec![[0.25f32; ACTION_DIM]; k as usize];
    let vectors = features(&mut rng, &params, n);
    let started = Instant::now();
    let mut ticks = 0usize;
    for (seq, x) in vectors.iter().enumerate() {
        let first = mcu.chunk(seq as u32, seq == 0, x, &actions)?.target.step;
        ticks += mcu.finish_chunk(first)?;
    }
    let secs = started.elapsed().as_secs_f64();
    let bytes = n * (768 + k as usize * ACTION_DIM) * 4;
    println!(
        "{n} chunks, {ticks} ticks in {secs:.1} s: {:.2} chunks/s, {:.0} bytes/s in; link {:?}",
        n as f64 / secs,
        bytes as f64 / secs,
        mcu.link_stats()
    );
    Ok(())
}
