//! Diagnostic: does the image reach ACT's output? Encoder memory and chunk
//! for the same qpos and the `top` frames of two seeds.
//! `cargo run --release -p host-harness --example act_image_path -- ACT_DIR SEED_A SEED_B`
use anyhow::Result;
use host_harness::act::policy::ActPolicy;
use host_harness::sim::env::{AlohaEnv, EarlyTermination, EnvConfig, RenderSettings};
use host_harness::sim::task::TaskId;
use tch::{Kind, Tensor};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (policy, info) = ActPolicy::load(args[1].as_ref(), tch::Device::Cpu)?;
    let c = policy.config().clone();
    let task: TaskId = info.task.parse()?;
    let render = RenderSettings::plain(c.image_height as usize, c.image_width as usize);
    let mut env =
        AlohaEnv::new(task.task, EnvConfig { episode_len: 400, early_termination: EarlyTermination::Never, render })?;
    let mut frames = Vec::new();
    let mut qpos = [0.0; 14];
    for seed in [&args[2], &args[3]] {
        qpos = env.reset(seed.parse()?)?.qpos;
        frames.push(Tensor::from_slice(env.render_top()?).view([1, c.image_height, c.image_width, 3]));
    }
    let pixel_diff = (frames[0].to_kind(Kind::Float) - frames[1].to_kind(Kind::Float)).abs().gt(0.0).sum(Kind::Float);
    println!("pixels that differ: {}", pixel_diff.double_value(&[]) / 3.0);
    let q = policy.normalization().normalize_qpos(&Tensor::from_slice(&qpos.map(|v| v as f32)).view([1, 14]));
    let out: Vec<_> = frames
        .iter()
        .map(|f| tch::no_grad(|| policy.model().forward_inference(&q, f, policy.kernels())).unwrap())
        .collect();
    let n = out[0].memory.size()[1];
    let diff = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
    let scale = |a: &Tensor| a.abs().max().double_value(&[]);
    println!(
        "memory: style token differs by {:.4}, state token by {:.4}, image tokens by {:.4} (max |value| {:.2})",
        diff(&out[0].memory.narrow(1, 0, 1), &out[1].memory.narrow(1, 0, 1)),
        diff(&out[0].memory.narrow(1, 1, 1), &out[1].memory.narrow(1, 1, 1)),
        diff(&out[0].memory.narrow(1, 2, n - 2), &out[1].memory.narrow(1, 2, n - 2)),
        scale(&out[0].memory)
    );
    println!("normalised chunks differ by up to {:.4}", diff(&out[0].actions, &out[1].actions));
    Ok(())
}
