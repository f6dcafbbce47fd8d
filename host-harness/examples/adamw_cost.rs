//! Diagnostic: the optimiser's share of an ACT training step, with AdamW
//! written out of place (a fresh tensor per operation) and in place
//! ([`train::adamw_update`], the trainer's), on a preset's variables.
//! `cargo run --release -p host-harness --example adamw_cost -- [PRESET] [REPS]`
use std::time::Instant;

use anyhow::Result;
use host_harness::act::policy::{ActPolicy, Normalization};
use host_harness::act::train::{self, BETA1, BETA2, EPS};
use host_harness::act::Preset;
use tch::{Device, Tensor};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let preset = Preset::load(args.get(1).map_or("cpu", String::as_str))?;
    let reps: usize = args.get(2).map_or(Ok(20), |r| r.parse())?;
    tch::manual_seed(0);
    let policy = ActPolicy::new(&preset.model, Normalization::identity(), Device::Cpu)?;
    let mut params: Vec<Tensor> = policy.var_store().trainable_variables();
    let grads: Vec<Tensor> = params.iter().map(|p| p.randn_like()).collect();
    let mut m: Vec<Tensor> = params.iter().map(Tensor::zeros_like).collect();
    let mut v: Vec<Tensor> = params.iter().map(Tensor::zeros_like).collect();
    let mut scratch: Vec<Tensor> = params.iter().map(Tensor::zeros_like).collect();
    let (lr, wd, c1, c2) = (1e-4, 1e-4, 1.0 - BETA1, 1.0 - BETA2);
    let count: i64 = params.iter().map(|p| p.numel() as i64).sum();
    println!("{} variables, {count} parameters, {} libtorch threads", params.len(), tch::get_num_threads());
    // Alternate the two versions so that load on the machine hits both alike.
    let (mut out_of_place, mut in_place) = (0.0, 0.0);
    tch::no_grad(|| {
        for rep in 0..=reps {
            let start = Instant::now();
            for i in 0..params.len() {
                m[i] = &m[i] * BETA1 + &grads[i] * (1.0 - BETA1);
                v[i] = &v[i] * BETA2 + grads[i].square() * (1.0 - BETA2);
                let update = (&m[i] / c1) / ((&v[i] / c2).sqrt() + EPS);
                let new = &params[i] * (1.0 - lr * wd) - update * lr;
                params[i].copy_(&new);
            }
            let a = start.elapsed().as_secs_f64();
            let start = Instant::now();
            for i in 0..params.len() {
                train::adamw_update(&mut params[i], &mut m[i], &mut v[i], &mut scratch[i], &grads[i], lr, wd, c1, c2);
            }
            let b = start.elapsed().as_secs_f64();
            if rep > 0 {
                (out_of_place, in_place) = (out_of_place + a, in_place + b);
            }
        }
    });
    let ms = |t: f64| t * 1e3 / reps as f64;
    println!(
        "AdamW step: out of place {:.2} ms, in place {:.2} ms ({reps} repetitions)",
        ms(out_of_place),
        ms(in_place)
    );
    Ok(())
}
