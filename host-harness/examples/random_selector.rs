//! A selector image with random weights for an ACT whose encoder gives D
//! features: `cargo run -p host-harness --example random_selector -- D OUT`.
//! Its decisions follow its input, which is what an equivalence check of two
//! runtimes needs (a trained one may pick one k' everywhere).

use anyhow::{bail, Context, Result};
use selector_core::testkit::{encode, features, random_params, Rng};
use selector_core::{Kind, PAPER_CANDIDATES};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [d, out] = args.as_slice() else { bail!("usage: random_selector D OUT.ksel") };
    let d: usize = d.parse().context("D must be a count of features")?;
    let mut rng = Rng(2026);
    let mut params = random_params(&mut rng, d, 64, &PAPER_CANDIDATES, 100);
    // ACT's features are of order 1; centre the normalisation there.
    if let Some(norm) = params.normalization.as_mut() {
        norm.mean.iter_mut().for_each(|m| *m *= 0.1);
        norm.std.iter_mut().for_each(|s| *s = 0.5);
    }
    let image = encode(&params, Kind::F32, &features(&mut rng, &params, 16));
    guarded_io::Output::file(std::path::Path::new(out)).replace(true).open()?.write(image.as_bytes())?;
    println!("wrote {out} ({} bytes, D = {d})", image.as_bytes().len());
    Ok(())
}
