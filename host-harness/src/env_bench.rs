//! `bench env`: physics-only and rendering control steps per second of both
//! tasks, beside gym-aloha's rate as `cargo xtask bench-peers` last measured
//! it on this machine (read from its results file, never written in here).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::demos::{DemoGenerator, DemoOptions};
use crate::sim::env::{AlohaEnv, EnvConfig, RenderSettings};
use crate::sim::task::{DemoSource, Task, TaskId};

/// One task's measurements.
#[derive(Debug, Serialize)]
pub struct TaskBench {
    /// Task name.
    pub task: &'static str,
    /// Physics only.
    pub physics_only_control_steps_per_s: f64,
    /// Rendering `top` after every step at 120x160.
    pub render_top_every_step_120x160_control_steps_per_s: f64,
    /// Rendering `top` after every step at 480x640.
    pub render_top_every_step_480x640_control_steps_per_s: f64,
    /// Rendering `top` after every step at 480x640 with shadows and MSAA x4.
    pub render_top_every_step_480x640_shadows_msaa4_control_steps_per_s: f64,
    /// gym-aloha's physics-only rate from the peers file (`null` without one).
    pub reference_gym_aloha_physics_only_control_steps_per_s: Option<f64>,
    /// This run's physics-only rate over the reference.
    pub physics_only_ratio_to_reference: Option<f64>,
}

/// The episode a measurement replays: object qpos at reset (7 per object)
/// and the demonstration's 14-D actions.
#[derive(Debug, Serialize)]
pub struct BenchEpisode {
    /// Object poses at reset.
    pub objects: Vec<f64>,
    /// The actions replayed.
    pub actions: Vec<[f64; 14]>,
}

/// What `bench env` writes.
#[derive(Debug, Serialize)]
pub struct EnvBench {
    /// Where the numbers come from.
    pub note: String,
    /// MuJoCo steps per control step.
    pub substeps_per_control_step: usize,
    /// CPUs available.
    pub cpus: usize,
    /// Load average when the run started (`null` off Linux).
    pub load_average_1min_at_start: Option<f64>,
    /// Per task.
    pub tasks: Vec<TaskBench>,
}

/// One task's row of `results/bench/env_peers.json` (the fields read here).
#[derive(Debug, Deserialize)]
struct PeerTask {
    task: String,
    physics_only_control_steps_per_s: f64,
}

/// `results/bench/env_peers.json` (the fields read here).
#[derive(Debug, Deserialize)]
struct PeerFile {
    tasks: Vec<PeerTask>,
}

/// gym-aloha's measured physics-only rate of `task` in the peers file.
///
/// # Errors
/// A peers file that exists but does not parse.
pub fn peer_physics_rate(peers: &Path, task: Task) -> Result<Option<f64>> {
    if !peers.exists() {
        return Ok(None);
    }
    let file: PeerFile = guarded_io::input::read_json(peers, "a peer benchmark file (from `cargo xtask bench-peers`)")?;
    Ok(file.tasks.iter().find(|t| t.task == task.name()).map(|t| t.physics_only_control_steps_per_s))
}

/// The replayed episode of `task`: seed 0's scripted demonstration (real
/// actions, so contacts are part of the cost).
fn bench_episode(task: Task) -> Result<BenchEpisode> {
    let mut gen = DemoGenerator::new(TaskId { task, source: DemoSource::Scripted }, DemoOptions::default())?;
    let demo = gen.generate(0)?;
    Ok(BenchEpisode { objects: demo.objects, actions: demo.action })
}

/// Control steps per second of `steps` steps of the episode, rendering
/// `top` after every step when `render` is set.
fn measure(task: Task, demo: &BenchEpisode, render: Option<RenderSettings>, steps: usize) -> Result<f64> {
    let config = EnvConfig { render: render.unwrap_or_default(), ..EnvConfig::default() };
    let mut env = AlohaEnv::new(task, config)?;
    env.reset_with_objects(&demo.objects)?;
    if render.is_some() {
        env.render_top()?; // the first frame uploads meshes and textures
    }
    let start = Instant::now();
    for t in 0..steps {
        if env.done() {
            env.reset_with_objects(&demo.objects)?;
        }
        env.step(&demo.actions[t % demo.actions.len()])?;
        if render.is_some() {
            env.render_top()?;
        }
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

/// Measures both tasks; returns the report and each task's replayed episode.
///
/// # Errors
/// A simulation or rendering failure, or an unreadable peers file.
pub fn bench_env(
    physics_steps: usize,
    render_steps: usize,
    peers: &Path,
) -> Result<(EnvBench, serde_json::Map<String, serde_json::Value>)> {
    anyhow::ensure!(physics_steps > 0 && render_steps > 0, "--physics-steps and --render-steps must be positive");
    let load_at_start = crate::machine::load_average_1min();
    let mut tasks = Vec::new();
    let mut episodes = serde_json::Map::new();
    for task in Task::ALL {
        let reference = peer_physics_rate(peers, task)?;
        let demo = bench_episode(task)?;
        let physics = measure(task, &demo, None, physics_steps)?;
        let small = measure(task, &demo, Some(RenderSettings::plain(120, 160)), render_steps)?;
        let large = measure(task, &demo, Some(RenderSettings::plain(480, 640)), render_steps)?;
        let shipped = RenderSettings { shadows: true, msaa_samples: 4, ..RenderSettings::plain(480, 640) };
        let shipped = measure(task, &demo, Some(shipped), (render_steps / 4).max(10))?;
        episodes.insert(task.name().to_string(), serde_json::to_value(&demo).context("episode to JSON")?);
        let ratio = reference.map(|r| physics / r);
        println!(
            "{task}: physics {physics:.0} steps/s ({}), render every step: 120x160 {small:.1}, 480x640 {large:.1}, 480x640 shadows+MSAA4 {shipped:.1} steps/s",
            match (reference, ratio) {
                (Some(r), Some(x)) => format!("{x:.2}x gym-aloha's {r:.0} from {}", peers.display()),
                _ => format!("no gym-aloha rate: {} is absent", peers.display()),
            }
        );
        tasks.push(TaskBench {
            task: task.name(),
            physics_only_control_steps_per_s: physics,
            render_top_every_step_120x160_control_steps_per_s: small,
            render_top_every_step_480x640_control_steps_per_s: large,
            render_top_every_step_480x640_shadows_msaa4_control_steps_per_s: shipped,
            reference_gym_aloha_physics_only_control_steps_per_s: reference,
            physics_only_ratio_to_reference: ratio,
        });
    }
    let report = EnvBench {
        note: format!(
            "Rust side; the reference rates are gym-aloha's as last measured by `cargo xtask bench-peers` ({}), not \
             in this run. Renders use the plain settings (no shadows, no MSAA) unless named.",
            peers.display()
        ),
        substeps_per_control_step: crate::sim::task::PHYSICS_SUBSTEPS,
        cpus: crate::machine::cpus(),
        load_average_1min_at_start: load_at_start,
        tasks,
    };
    Ok((report, episodes))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The committed peers file gives a rate per task.
    #[test]
    fn reference_rates_come_from_the_peers_file() {
        let peers = Path::new(env!("CARGO_MANIFEST_DIR")).join("../results/bench/env_peers.json");
        for task in Task::ALL {
            let rate = peer_physics_rate(&peers, task).unwrap().unwrap();
            assert!(rate > 0.0);
        }
        assert_eq!(peer_physics_rate(Path::new("/nonexistent/peers.json"), Task::Insertion).unwrap(), None);
    }
}
