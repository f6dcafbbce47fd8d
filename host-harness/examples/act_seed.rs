//! Diagnostic: ACT's first chunk and its k = 100 closed loop on any seed,
//! against the scripted demonstration of that seed (right arm, per joint).
//! `cargo run --release -p host-harness --example act_seed -- ACT_DIR SEED...`
use anyhow::Result;
use host_harness::act::policy::ActPolicy;
use host_harness::demos::{DemoGenerator, DemoOptions};
use host_harness::sim::env::{AlohaEnv, EarlyTermination, EnvConfig, RenderSettings};
use host_harness::sim::task::TaskId;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (policy, info) = ActPolicy::load(args[1].as_ref(), tch::Device::Cpu)?;
    let c = policy.config().clone();
    let task: TaskId = info.task.parse()?;
    let mut gen = DemoGenerator::new(task, DemoOptions::default())?;
    let render = RenderSettings::plain(c.image_height as usize, c.image_width as usize);
    let mut env =
        AlohaEnv::new(task.task, EnvConfig { episode_len: 400, early_termination: EarlyTermination::Never, render })?;
    let mut previous: Option<(Vec<[f64; 14]>, Vec<[f64; 14]>)> = None;
    for seed in args[2..].iter().map(|s| s.parse::<u64>()) {
        let seed = seed?;
        let demo = gen.generate(seed)?;
        let obs = env.reset_with_objects(&demo.objects)?;
        let frame = env.render_top()?.to_vec();
        let out = policy.infer_frames(&[obs.qpos], &[&frame])?;
        let chunk = out.chunk(0);
        let err =
            |i: usize| -> Vec<String> { (7..13).map(|j| format!("{:+.3}", chunk[i][j] - demo.action[i][j])).collect() };
        println!("seed {seed} objects {:?}", &demo.objects[..3]);
        // Same start pose, another image: how much do the chunk and the
        // demonstration change with the cube's position?
        if let Some((prev_chunk, prev_demo)) = &previous {
            let max_diff = |a: &[[f64; 14]], b: &[[f64; 14]]| {
                a.iter().zip(b).flat_map(|(x, y)| x.iter().zip(y).map(|(u, v)| (u - v).abs())).fold(0.0, f64::max)
            };
            println!(
                "  vs the previous seed: first chunks differ by up to {:.3} rad, demonstrations by up to {:.3}",
                max_diff(&chunk, prev_chunk),
                max_diff(&demo.action[..100], prev_demo)
            );
        }
        previous = Some((chunk.clone(), demo.action[..100].to_vec()));
        for i in [0, 30, 60, 90, 99] {
            println!("  first chunk, step {i:2}: right-arm joint error (pred - demo) {:?}", err(i));
        }
        let mut q = obs.qpos;
        let mut max_reward = 0;
        for t in (0..400usize).step_by(100) {
            let frame = env.render_top()?.to_vec();
            let out = policy.infer_frames(&[q], &[&frame])?;
            for (i, a) in out.chunk(0).iter().enumerate() {
                if (t + i) % 50 == 0 {
                    let d = &demo.qpos[t + i];
                    let e: Vec<String> = (7..13).map(|j| format!("{:+.3}", q[j] - d[j])).collect();
                    println!("  closed loop t={:3}: right-arm qpos - demo {e:?}, reward so far {max_reward}", t + i);
                }
                let o = env.step(a)?;
                q = o.observation.qpos;
                max_reward = max_reward.max(o.reward);
            }
        }
        println!("  max reward {max_reward} (demo {})", demo.tracker.max_reward);
    }
    Ok(())
}
