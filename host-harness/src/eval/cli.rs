//! `host-harness eval`: run policies on paired seeds and merge the results
//! into `results/<task>/eval.json`.

use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use selector_core::encode::AlignedImage;

use super::executor::{run_episode, EpisodeRecord, Executor};
use super::report::{extend_into, merge_into, recorded_episodes};
use crate::act::policy::ActPolicy;
use crate::hil::{Mcu, McuOptions};
use crate::sim::env::{AlohaEnv, EarlyTermination, EnvConfig, RenderSettings};
use crate::sim::task::TaskId;

/// Arguments of `eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Task id.
    #[arg(long)]
    pub task: TaskId,
    /// ACT checkpoint folder (holding model.safetensors and config.json).
    #[arg(long)]
    pub act: PathBuf,
    /// Comma-separated policies: fixed_kN, temporal_ensemble, and
    /// adaptive_f32=IMAGE.ksel / adaptive_q8=IMAGE.ksel (selector-core on the
    /// host; with `--executor mcu` on the firmware) or adaptive_mcu=FLASH.bin (a flash binary under QEMU).
    #[arg(long, default_value = "fixed_k100,fixed_k30,fixed_k50,fixed_k70,fixed_k90,temporal_ensemble")]
    pub policies: String,
    /// Episodes per policy; episode i starts from seed `seed_start + i`.
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    /// First seed (disjoint from the demonstration seeds by default).
    #[arg(long, default_value_t = super::DEFAULT_EVAL_SEED_START)]
    pub seed_start: u64,
    /// Temporal-ensembling weight decay m.
    #[arg(long, default_value_t = 0.01)]
    pub ensemble_m: f64,
    /// Output file (default results/<task>/eval.json).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Where the adaptive policies' selector runs: selector-core on the host,
    /// or the firmware under QEMU (each `.ksel` is flashed at its slot; the
    /// results are named `adaptive_mcu`, and `adaptive_mcu_q8` for q8).
    #[arg(long, value_enum, default_value_t = SelectorSite::Host)]
    pub executor: SelectorSite,
    /// Keep the episodes a policy already has in the output file and run
    /// only its missing seeds of `seed_start..seed_start + episodes` (to
    /// continue a killed run, or to extend 50 episodes to 200). Without it,
    /// a policy's new episodes replace its old ones.
    #[arg(long)]
    pub resume: bool,
    /// `I/N`: run only the episodes i with i % N == I, so that N processes
    /// share one evaluation (needs `--resume`; they merge into one file).
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<Shard>,
}

/// One of N processes sharing an evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This process's index, below `count`.
    pub index: usize,
    /// Number of processes.
    pub count: usize,
}

/// Parses `I/N` with I < N.
fn parse_shard(text: &str) -> Result<Shard, String> {
    let (i, n) = text.split_once('/').ok_or_else(|| format!("expected I/N, got {text:?}"))?;
    let index: usize = i.trim().parse().map_err(|_| format!("bad shard index {i:?}"))?;
    let count: usize = n.trim().parse().map_err(|_| format!("bad shard count {n:?}"))?;
    if index >= count {
        return Err(format!("shard {index}/{count}: the index must be below the count"));
    }
    Ok(Shard { index, count })
}

/// Episodes written to the eval file at least this often, so that a killed
/// run loses at most this many.
const MERGE_EVERY: usize = 10;

/// Where an adaptive policy's selector runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SelectorSite {
    /// selector-core on the host.
    Host,
    /// The Cortex-M4F firmware under QEMU, in the loop.
    Mcu,
}

/// Boots the firmware with the selector image `path` (or a flash binary).
fn spawn_mcu(path: &str, image: Option<&AlignedImage>) -> Result<Executor> {
    let flash = match image {
        Some(image) => {
            let stem = std::path::Path::new(path).file_stem().map_or("selector".into(), |s| s.to_string_lossy());
            crate::hil::checks::write_flash(Some(image.as_bytes()), &format!("eval-{stem}"))?
        }
        None => PathBuf::from(path),
    };
    let mcu = Mcu::spawn(&flash, McuOptions::default())?;
    if mcu.boot.mode != selector_core::link::Mode::Adaptive {
        bail!(
            "the firmware rejected the image in {path} (error {}); it would run in fallback",
            selector_core::Error::code_name(mcu.boot.image_error)
        );
    }
    Ok(Executor::Mcu { mcu: Box::new(mcu), next_seq: 0 })
}

/// Parses one policy spec into its name and executor; with `site` = MCU the
/// adaptive images run on the firmware.
pub fn parse_policy(spec: &str, ensemble_m: f64, site: SelectorSite) -> Result<(String, Executor)> {
    let (name, arg) = spec.split_once('=').map_or((spec, None), |(n, a)| (n, Some(a)));
    if site == SelectorSite::Mcu {
        if let (Some(path), "adaptive_f32" | "adaptive_q8") = (arg, name) {
            let image = AlignedImage::read(path.as_ref()).with_context(|| format!("reading selector image {path}"))?;
            let result = if name == "adaptive_q8" { "adaptive_mcu_q8" } else { "adaptive_mcu" };
            return Ok((result.to_string(), spawn_mcu(path, Some(&image))?));
        }
    }
    let executor = match (name, arg) {
        ("temporal_ensemble", None) => Executor::TemporalEnsemble { m: ensemble_m },
        (n, None) if n.starts_with("fixed_k") => {
            let k = n["fixed_k".len()..].parse().with_context(|| format!("bad policy {n}: expected fixed_k<N>"))?;
            Executor::Fixed { k }
        }
        ("adaptive_f32" | "adaptive_q8", Some(path)) => {
            let image = AlignedImage::read(path.as_ref()).with_context(|| format!("reading selector image {path}"))?;
            Executor::Adaptive { image }
        }
        ("adaptive_mcu", Some(path)) => spawn_mcu(path, None)?,
        _ => bail!("unknown policy {spec:?}: use fixed_kN, temporal_ensemble, adaptive_f32=FILE, adaptive_q8=FILE or adaptive_mcu=FILE"),
    };
    Ok((name.to_string(), executor))
}

/// Runs `eval`.
pub fn eval(args: &EvalArgs) -> Result<()> {
    let (policy, _) = ActPolicy::load(&args.act, tch::Device::Cpu)?;
    let config = policy.config();
    let render = RenderSettings::plain(config.image_height as usize, config.image_width as usize);
    let env_config =
        EnvConfig { episode_len: args.task.episode_len(), early_termination: EarlyTermination::Never, render };
    let mut env = AlohaEnv::new(args.task.task, env_config)?;
    let task = args.task.to_string();
    let out = args.out.clone().unwrap_or_else(|| PathBuf::from("results").join(&task).join("eval.json"));
    ensure!(args.shard.is_none() || args.resume, "--shard needs --resume: the shards merge into one file");
    for spec in args.policies.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (name, mut executor) = parse_policy(spec, args.ensemble_m, args.executor)?;
        let wanted: Vec<u64> = (0..args.episodes)
            .filter(|i| args.shard.is_none_or(|s| i % s.count == s.index))
            .map(|i| args.seed_start + i as u64)
            .collect();
        let done: std::collections::BTreeSet<u64> = if args.resume {
            recorded_episodes(&out, &task, args.seed_start, &name)?.iter().map(|e| e.seed).collect()
        } else {
            Default::default()
        };
        let seeds: Vec<u64> = wanted.into_iter().filter(|s| !done.contains(s)).collect();
        if args.resume {
            println!("{name}: {} episodes recorded, {} to run", done.len(), seeds.len());
        }
        let bar = ProgressBar::new(seeds.len() as u64);
        bar.set_style(
            ProgressStyle::with_template("{prefix:>18} [{bar:30}] {pos}/{len} {msg} ({eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.set_prefix(name.clone());
        let mut episodes: Vec<EpisodeRecord> = Vec::with_capacity(seeds.len());
        let mut doc = None;
        for (i, &seed) in seeds.iter().enumerate() {
            let record = run_episode(&policy, &mut env, seed, &mut executor)?;
            episodes.push(record);
            let s = episodes.iter().filter(|e| e.success).count();
            bar.set_message(format!("success {s}/{}", episodes.len()));
            bar.inc(1);
            // No terminal (a background run): a log line every 25 episodes.
            if bar.is_hidden() && (i + 1) % 25 == 0 {
                eprintln!("eval {name}: {}/{} episodes, success {s}", i + 1, seeds.len());
            }
            // Merge as we go: a killed run keeps what it finished, and
            // `--resume` picks up from there.
            if (i + 1) % MERGE_EVERY == 0 || i + 1 == seeds.len() {
                doc = Some(merge_policy(&out, &task, args.seed_start, &name, &episodes, args.resume)?);
            }
        }
        bar.finish();
        let doc = match doc {
            Some(doc) => doc,
            None => merge_policy(&out, &task, args.seed_start, &name, &episodes, args.resume)?,
        };
        let p = &doc["policies"][&name];
        println!(
            "{name:>18}: {}/{} success ({:.1}%, Wilson 95% [{:.1}, {:.1}]), {:.1} ACT queries/episode",
            p["successes"],
            p["episodes"],
            100.0 * p["success_rate"].as_f64().unwrap_or(0.0),
            100.0 * p["wilson95"][0].as_f64().unwrap_or(0.0),
            100.0 * p["wilson95"][1].as_f64().unwrap_or(0.0),
            p["mean_act_queries"].as_f64().unwrap_or(0.0)
        );
    }
    println!("wrote {}", out.display());
    Ok(())
}

/// Writes policy `name`'s `episodes` into the eval file at `out` under an
/// exclusive lock on `<out>.lock` (so that several eval processes can share
/// the file). With `keep_recorded`, the episodes already in the file for
/// other seeds stay (read under the lock, so other shards' are kept too);
/// else `episodes` replace them.
fn merge_policy(
    out: &Path,
    task: &str,
    seed_start: u64,
    name: &str,
    episodes: &[EpisodeRecord],
    keep_recorded: bool,
) -> Result<serde_json::Value> {
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let lock_path = out.with_extension("json.lock");
    let lock = std::fs::File::create(&lock_path).with_context(|| format!("cannot create {}", lock_path.display()))?;
    lock.lock().with_context(|| format!("cannot lock {}", lock_path.display()))?;
    let doc = if keep_recorded {
        extend_into(out, task, seed_start, name, episodes)
    } else {
        merge_into(out, task, seed_start, &[(name.to_string(), episodes.to_vec())])
    };
    drop(lock);
    doc
}

/// Arguments of `plot`.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// Results folder: every `<results>/<task>/eval.json` is plotted.
    #[arg(long, default_value = "results")]
    pub results: PathBuf,
    /// Output folder (default `<results>/plots`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Every `<results>/<task>/eval.json`, sorted.
fn eval_files(results: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(results)
        .with_context(|| format!("cannot read {}", results.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.path().join("eval.json"))
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("no {}/<task>/eval.json files: run `host-harness eval` first", results.display());
    }
    Ok(files)
}

/// Options of `table`.
#[derive(Debug, Args)]
pub struct TableArgs {
    /// Results folder: every `<results>/<task>/eval.json` goes into the table.
    #[arg(long, default_value = "results")]
    pub results: PathBuf,
    /// Also write the table to this Markdown file (between the
    /// `<!-- table -->` markers when the file has them, else the whole file).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `table`: prints the comparison table and optionally writes it.
pub fn table(args: &TableArgs) -> Result<()> {
    let table = super::table::markdown(&eval_files(&args.results)?)?;
    print!("{table}");
    if let Some(path) = &args.out {
        let (start, end) = ("<!-- table -->", "<!-- /table -->");
        let old = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
        };
        let text = match (old.find(start), old.find(end)) {
            (Some(a), Some(b)) if a < b => format!("{}{start}\n{table}{}", &old[..a], &old[b..]),
            _ => format!("{start}\n{table}{end}\n"),
        };
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Runs `plot`.
pub fn plot(args: &PlotArgs) -> Result<()> {
    let files = eval_files(&args.results)?;
    let out = args.out.clone().unwrap_or_else(|| args.results.join("plots"));
    for path in super::plots::write_all(&files, &out)? {
        println!("wrote {}", path.display());
    }
    Ok(())
}
