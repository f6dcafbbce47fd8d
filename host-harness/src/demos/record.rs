//! `record`: successful demonstrations written as a dataset folder
//! (`episode_0.hdf5`, `episode_1.hdf5`, ...), resumable after a kill.
//!
//! Seeds are tried in order from the first seed; an episode is kept when
//! its replay reached reward 4 and held it for 10 steps. A folder that
//! already holds episodes is continued only when asked (`resume`): after its
//! last episode's seed, so that the finished folder equals one written
//! without interruption (the demonstrations are deterministic per seed).

use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};

use super::{DemoGenerator, DemoOptions, Demonstration};
use crate::dataset::{episode_file_name, read_episode, write_episode_in, Episode, EpisodeMetadata};
use crate::sim::env::RenderSettings;
use crate::sim::task::{DemoSource, Task, TaskId};

/// What `record` writes.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// Task id.
    pub task: TaskId,
    /// Episodes the folder holds when done.
    pub episodes: usize,
    /// The dataset folder.
    pub out: PathBuf,
    /// First seed tried.
    pub seed_start: u64,
    /// Attempts allowed per missing episode (`None`: the task's default).
    pub max_attempts_per_episode: Option<usize>,
    /// Physics settings of the generator (torquescale, tracking iterations).
    pub physics: DemoOptions,
    /// How the images are rendered.
    pub render: RenderSettings,
    /// gzip the images.
    pub compress: bool,
    /// Continue a folder that already holds episodes.
    pub resume: bool,
    /// Show a progress bar.
    pub progress: bool,
}

/// What a finished `record` did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordReport {
    /// Episodes already in the folder when it started.
    pub found: usize,
    /// Episodes written by this run.
    pub written: usize,
    /// Seeds tried by this run.
    pub tried: usize,
    /// First seed this run tried.
    pub first_seed: u64,
    /// One past the last seed this run tried.
    pub next_seed: u64,
}

/// Attempts per requested episode before `record` gives up: about twice the
/// attempts a held success needs (1 / `held_success_rate` of
/// `results/<task>/scripted.json`; 19 per demonstration were measured on
/// sim_insertion_human).
pub fn default_attempts_per_episode(task: TaskId) -> usize {
    match (task.task, task.source) {
        (Task::Insertion, DemoSource::HumanProxy) => 40,
        _ => 3,
    }
}

/// The episodes already in `dir`: `episode_0.hdf5 .. episode_{n-1}.hdf5`,
/// each readable, of `task`, rendered as `render`.
///
/// # Errors
/// A gap in the numbering, an unreadable or foreign episode, or one
/// rendered otherwise; each names the file.
pub fn existing_episodes(dir: &Path, task: TaskId, render: RenderSettings) -> Result<Vec<EpisodeMetadata>> {
    let mut indices: Vec<usize> = Vec::new();
    if dir.exists() {
        for entry in std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))? {
            let name = entry?.file_name().to_string_lossy().to_string();
            if let Some(i) = name.strip_prefix("episode_").and_then(|r| r.strip_suffix(".hdf5")) {
                indices.push(i.parse().with_context(|| format!("{}: {name} is not episode_<N>.hdf5", dir.display()))?);
            }
        }
    }
    indices.sort_unstable();
    let mut found = Vec::new();
    for (expected, &i) in indices.iter().enumerate() {
        ensure!(i == expected, "{}: episode_{expected}.hdf5 is missing before episode_{i}.hdf5", dir.display());
        let path = dir.join(episode_file_name(i));
        let episode = read_episode(&path, None)?;
        let meta = episode
            .metadata
            .with_context(|| format!("{}: no recording metadata; it was not written by `record`", path.display()))?;
        ensure!(meta.task_id == task.to_string(), "{} holds a {} episode, not {task}", path.display(), meta.task_id);
        ensure!(
            (meta.render.height, meta.render.width) == (render.height, render.width),
            "{} has {}x{} images; this run renders {}x{}",
            path.display(),
            meta.render.height,
            meta.render.width,
            render.height,
            render.width
        );
        if let Some(previous) = found.last().map(|m: &EpisodeMetadata| m.seed) {
            ensure!(meta.seed > previous, "{}: seed {} does not follow seed {previous}", path.display(), meta.seed);
        }
        found.push(meta);
    }
    Ok(found)
}

/// Refuses an output that is a file, or a folder holding anything but
/// `record`'s episodes: record writes only into a new or empty folder or
/// one of its own, so a user's files are never mixed with episodes.
///
/// # Errors
/// Names the first few foreign entries.
fn check_own_folder(dir: &Path) -> Result<()> {
    if !dir.exists() {
        return Ok(());
    }
    ensure!(dir.is_dir(), "--out {} is a file, not a folder of episodes; choose another --out", dir.display());
    let mut foreign = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))? {
        let name = entry?.file_name().to_string_lossy().to_string();
        // A killed run's leftover `.episode_N.hdf5.partial` is ours too.
        let episode = name.strip_prefix('.').and_then(|n| n.strip_suffix(".partial")).unwrap_or(&name);
        let ours = episode.strip_prefix("episode_").and_then(|r| r.strip_suffix(".hdf5")).is_some();
        if !ours {
            foreign.push(name);
        }
    }
    foreign.sort();
    ensure!(
        foreign.is_empty(),
        "{} holds files that are not recorded episodes ({}{}); record writes only into a new or empty folder or \
         one of its own: choose another --out",
        dir.display(),
        foreign.iter().take(3).cloned().collect::<Vec<_>>().join(", "),
        if foreign.len() > 3 { ", ..." } else { "" }
    );
    Ok(())
}

/// Runs `record` (see the module docs).
///
/// # Errors
/// A folder holding episodes without `resume`; an episode of the folder
/// that is unreadable or does not fit; too few successes within the attempt
/// budget (the episodes written are kept, and the error says how to go on).
pub fn record(o: &RecordOptions) -> Result<RecordReport> {
    ensure!(o.episodes > 0, "--episodes must be at least 1");
    check_own_folder(&o.out)?;
    let found = existing_episodes(&o.out, o.task, o.render)?;
    if !found.is_empty() && !o.resume {
        bail!(
            "{} already holds {} episodes (seeds {}..={}); pass --resume to continue after the last one, or \
             choose another --out",
            o.out.display(),
            found.len(),
            found[0].seed,
            found[found.len() - 1].seed
        );
    }
    ensure!(
        found.len() <= o.episodes,
        "{} holds {} episodes, more than the {} asked for",
        o.out.display(),
        found.len(),
        o.episodes
    );
    // Checked above: new, empty, or a folder of record's own episodes.
    let output = guarded_io::Output::folder(&o.out).continues().open()?;
    let first_seed = found.last().map_or(o.seed_start, |m| m.seed + 1);
    if !found.is_empty() {
        println!(
            "record: {} holds {} episodes; continuing from seed {first_seed} (after the last episode's seed)",
            o.out.display(),
            found.len()
        );
    }
    let rendering = DemoOptions { render: Some(o.render), ..o.physics };
    // Physics-only first: rendering is the slow part, so failures are not rendered.
    let mut checker = DemoGenerator::new(o.task, o.physics)?;
    let mut renderer = DemoGenerator::new(o.task, rendering)?;
    let generator_params = match o.task.source {
        DemoSource::Scripted => "{}".to_string(),
        DemoSource::HumanProxy => serde_json::to_string(&o.physics.human)?,
    };
    let missing = o.episodes - found.len();
    let bar = if o.progress {
        crate::progress::bar(missing as u64, &format!("{} -> {}", o.task, o.out.display()))
    } else {
        indicatif::ProgressBar::hidden()
    };
    let per_episode = o.max_attempts_per_episode.unwrap_or(default_attempts_per_episode(o.task)).max(1);
    let max_attempts = missing.saturating_mul(per_episode);
    let (mut kept, mut tried) = (found.len(), 0usize);
    let mut seed = first_seed;
    while kept < o.episodes {
        ensure!(
            tried < max_attempts,
            "only {} of {} episodes succeeded in {tried} attempts (seeds {first_seed}..{seed}); the {kept} written \
             are kept. Continue with --resume, or raise --max-attempts-per-episode (now {per_episode})",
            kept - found.len(),
            missing
        );
        tried += 1;
        let probe = checker.generate(seed)?;
        if probe.held_success() {
            let demo = renderer.replay(seed, &probe.objects, &probe.action)?;
            ensure!(
                demo.rewards == probe.rewards,
                "seed {seed}: the rendered replay diverged from the physics-only one"
            );
            let episode = to_episode(&demo, &o.physics, &generator_params)?;
            write_episode_in(&output, &episode_file_name(kept), &episode, o.compress)?;
            kept += 1;
            bar.inc(1);
        }
        seed = seed.checked_add(1).context("ran out of seeds")?;
    }
    bar.finish_and_clear();
    Ok(RecordReport { found: found.len(), written: kept - found.len(), tried, first_seed, next_seed: seed })
}

/// Converts a rendered demonstration to a dataset episode with metadata.
/// `options` are the generator's (their torquescale and tracking iterations
/// go into the metadata).
///
/// # Errors
/// When the demonstration was not rendered.
pub fn to_episode(demo: &Demonstration, options: &DemoOptions, generator_params: &str) -> Result<Episode> {
    let render = demo.render.context("the demonstration has no images")?;
    let f32_rows = |rows: &[[f64; 14]]| rows.iter().map(|r| r.map(|v| v as f32)).collect::<Vec<_>>();
    Ok(Episode {
        qpos: f32_rows(&demo.qpos),
        qvel: f32_rows(&demo.qvel),
        action: f32_rows(&demo.action),
        height: render.height,
        width: render.width,
        images: demo.images.clone(),
        metadata: Some(EpisodeMetadata {
            task_id: demo.task_id.to_string(),
            seed: demo.seed,
            demo_source: demo.task_id.source.label().to_string(),
            render,
            weld_torquescale: options.weld_torquescale,
            generator_params: generator_params.to_string(),
            max_reward: demo.tracker.max_reward,
            held_success: demo.held_success(),
            tracking_iterations: Some(options.tracking_iterations as u64),
        }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `record`'s default budget covers the measured demonstration rates:
    /// at least the expected attempts per held success, for every task.
    #[test]
    fn default_attempt_budget_covers_measured_held_rates() {
        for task in Task::ALL {
            for source in [DemoSource::Scripted, DemoSource::HumanProxy] {
                let id = TaskId { task, source };
                let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../results/{id}/scripted.json"));
                let text = std::fs::read_to_string(&path).unwrap();
                let json: serde_json::Value = serde_json::from_str(&text).unwrap();
                let held = json["held_success_rate"].as_f64().unwrap();
                let needed = 1.0 / held;
                let budget = default_attempts_per_episode(id) as f64;
                assert!(budget >= needed, "{id}: budget {budget} < {needed:.1} attempts per held success");
            }
        }
    }
}
