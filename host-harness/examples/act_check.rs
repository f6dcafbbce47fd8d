//! Diagnostic: does a trained ACT reproduce its own training data, and does
//! the environment's first frame match the recorded one?
//! `cargo run --release -p host-harness --example act_check -- ACT_DIR DATA_DIR`
use anyhow::Result;
use host_harness::act::policy::ActPolicy;
use host_harness::dataset::read_episode;
use host_harness::sim::env::{AlohaEnv, EarlyTermination, EnvConfig, RenderSettings};
use host_harness::sim::task::TaskId;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (policy, info) = ActPolicy::load(args[1].as_ref(), tch::Device::Cpu)?;
    let c = policy.config().clone();
    let ep = read_episode(&std::path::Path::new(&args[2]).join("episode_0.hdf5"), None)?;
    let frame = (ep.height * ep.width * 3) as usize;
    for t in [0usize, 100, 200] {
        let q: [f64; 14] = std::array::from_fn(|i| ep.qpos[t][i] as f64);
        let out = policy.infer_frames(&[q], &[&ep.images[t * frame..(t + 1) * frame]])?;
        let chunk = out.chunk(0);
        let err: f64 = (0..100.min(ep.len() - t))
            .map(|i| (0..14).map(|j| (chunk[i][j] - ep.action[t + i][j] as f64).abs()).sum::<f64>() / 14.0)
            .sum::<f64>()
            / 100.0;
        println!("t={t}: mean |predicted - recorded action| = {err:.4} rad; first pred {:?}", &chunk[0][..7]);
        println!("       recorded {:?}", &ep.action[t][..7]);
    }
    let task: TaskId = info.task.parse()?;
    let render = RenderSettings::plain(c.image_height as usize, c.image_width as usize);
    let mut env =
        AlohaEnv::new(task.task, EnvConfig { episode_len: 400, early_termination: EarlyTermination::Never, render })?;
    let obs = env.reset(ep.metadata.as_ref().map_or(0, |m| m.seed))?;
    let img = env.render_top()?.to_vec();
    let diff: f64 =
        img.iter().zip(&ep.images[..frame]).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>() / frame as f64;
    println!(
        "env reset frame vs recorded frame 0: mean abs pixel diff {diff:.2}; qpos[0..3] env {:?} rec {:?}",
        &obs.qpos[..3],
        &ep.qpos[0][..3]
    );
    // Closed loop on the training seed, k = 100, against the demonstration.
    let mut q = obs.qpos;
    let mut max_reward = 0;
    for t in (0..400usize).step_by(100) {
        let frame = env.render_top()?.to_vec();
        let out = policy.infer_frames(&[q], &[&frame])?;
        for (i, a) in out.chunk(0).iter().enumerate() {
            if (t + i) % 25 == 0 {
                let rec = &ep.qpos[(t + i).min(ep.len() - 1)];
                let dev: f64 = (0..14).map(|j| (q[j] - rec[j] as f64).abs()).sum::<f64>() / 14.0;
                println!("t={:3} mean |qpos - demo qpos| {dev:.3}; reward so far {max_reward}", t + i);
            }
            let o = env.step(a)?;
            q = o.observation.qpos;
            max_reward = max_reward.max(o.reward);
        }
    }
    println!("closed-loop max reward on the training seed: {max_reward}");
    Ok(())
}
