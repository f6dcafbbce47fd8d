//! `cargo xtask run`: the main job on the shipped weights, or the whole
//! pipeline from scratch or from a given ACT (see the crate docs).

use std::path::Path;

use anyhow::{bail, Context, Result};
use guarded_io::input::read_json;

use crate::outputs::fresh_folder;
use crate::{firmware, harness, mcu_tool, setup, verify_manifest};

/// Options of `cargo xtask run`.
struct RunOptions {
    from_scratch: bool,
    preset: String,
    task: String,
    /// Episodes per policy of the main job (the MCU set is a tenth of it).
    episodes: usize,
    /// Episodes of temporal ensembling in the main job (0: none).
    te_episodes: usize,
    /// An ACT checkpoint (for example from `import-lerobot`) the pipeline
    /// starts from instead of recording demonstrations and training ACT.
    act: Option<String>,
}

/// The N of the `fixed_k<N>_te` rules the main job evaluates (the frontier
/// of issue 28 without N = 5, which alone costs as much as the rest).
const FRONTIER_N: [usize; 7] = [100, 70, 50, 40, 30, 20, 10];

/// The four task ids, for `--task all`.
const TASKS: [&str; 4] =
    ["sim_transfer_cube_scripted", "sim_transfer_cube_human", "sim_insertion_scripted", "sim_insertion_human"];

fn parse_run(args: &[String]) -> Result<RunOptions> {
    let mut o = RunOptions {
        from_scratch: false,
        preset: "smoke".into(),
        // The task where the selector's effect is visible (see the README).
        task: "sim_transfer_cube_human".into(),
        episodes: 50,
        te_episodes: 10,
        act: None,
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--from-scratch" => o.from_scratch = true,
            "--act" => {
                let dir = it.next().context("--act needs an ACT checkpoint folder")?;
                let dir = std::fs::canonicalize(dir).with_context(|| format!("--act {dir}: no such folder"))?;
                o.act = Some(dir.display().to_string());
            }
            "--preset" => o.preset = it.next().context("--preset needs smoke or cpu")?.clone(),
            "--task" => o.task = it.next().context("--task needs a task id or all")?.clone(),
            "--episodes" => {
                o.episodes =
                    it.next().context("--episodes needs a number")?.parse().context("--episodes needs a number")?
            }
            "--te-episodes" => {
                o.te_episodes = it
                    .next()
                    .context("--te-episodes needs a number")?
                    .parse()
                    .context("--te-episodes needs a number")?
            }
            other => {
                bail!("unknown option {other}; usage: cargo xtask run [--from-scratch --preset smoke|cpu] [--act DIR] [--task T|all] [--episodes N] [--te-episodes N]")
            }
        }
    }
    if !["smoke", "cpu"].contains(&o.preset.as_str()) {
        bail!("--preset must be smoke or cpu");
    }
    // The shipped selectors read the shipped ACT's features: another ACT
    // needs its own selector, so --act runs the pipeline.
    if o.act.is_some() {
        if o.task == "all" {
            bail!("--act takes one --task (the one its ACT was trained for)");
        }
        o.from_scratch = true;
    }
    Ok(o)
}

/// The whole pipeline for one task: record demonstrations, train ACT, train
/// the selector, export f32 and q8 images and a flash image, evaluate vanilla
/// ACT against the adaptive selector on the host and with the MCU in the loop.
fn pipeline(root: &Path, o: &RunOptions) -> Result<()> {
    let s = |x: &str| x.to_string();
    let work = root.join("target").join("pipeline").join(&o.preset).join(&o.task);
    // A fresh folder each run (documented): the commands refuse to overwrite results.
    let _work = fresh_folder(&work)?;
    let p = |name: &str| work.join(name).display().to_string();
    let smoke = o.preset == "smoke";
    // Smoke: a few tiny episodes; cpu: 200 demonstrations (the CPU preset's
    // backbone trains from scratch; see presets/act/cpu.toml) and the cpu presets.
    let (demos, height, width) = if smoke { ("4", "48", "64") } else { ("200", "120", "160") };
    let (eval_eps, mcu_eps) = if smoke { ("4", "2") } else { ("200", "50") };
    let act = match &o.act {
        // A given ACT (imported from LeRobot, say): no demonstrations, no ACT training.
        Some(act) => act.clone(),
        None => {
            harness(&[
                s("record"),
                s("--task"),
                o.task.clone(),
                s("--episodes"),
                s(demos),
                s("--out"),
                p("data"),
                s("--height"),
                s(height),
                s("--width"),
                s(width),
            ])?;
            harness(&[
                s("train-act"),
                s("--task"),
                o.task.clone(),
                s("--preset"),
                o.preset.clone(),
                s("--data"),
                p("data"),
                s("--out"),
                p("act"),
            ])?;
            p("act/best")
        }
    };
    harness(&[
        s("train-selector"),
        s("--task"),
        o.task.clone(),
        s("--act"),
        act.clone(),
        s("--out"),
        p("selector"),
        s("--preset"),
        o.preset.clone(),
    ])?;
    harness(&[
        s("export"),
        s("--selector"),
        p("selector"),
        s("--format"),
        s("f32"),
        s("--out"),
        p("selector.f32.ksel"),
    ])?;
    harness(&[s("export"), s("--selector"), p("selector"), s("--format"), s("q8"), s("--out"), p("selector.q8.ksel")])?;
    mcu_tool(&["flash-image", "--weights", &p("selector.f32.ksel"), "--out", &p("flash.f32.bin")])?;
    let out = p("eval.json");
    let policies = format!(
        "fixed_k100,temporal_ensemble,adaptive_f32={},adaptive_q8={}",
        p("selector.f32.ksel"),
        p("selector.q8.ksel")
    );
    harness(&[
        s("eval"),
        s("--task"),
        o.task.clone(),
        s("--act"),
        act.clone(),
        s("--policies"),
        policies,
        s("--episodes"),
        s(eval_eps),
        s("--out"),
        out.clone(),
    ])?;
    harness(&[
        s("eval"),
        s("--task"),
        o.task.clone(),
        s("--act"),
        act,
        s("--policies"),
        format!("adaptive_mcu={}", p("flash.f32.bin")),
        s("--episodes"),
        s(mcu_eps),
        s("--out"),
        out.clone(),
    ])?;
    println!("xtask run: pipeline done; results in {out}");
    Ok(())
}

pub fn run(root: &Path, args: &[String]) -> Result<()> {
    let options = parse_run(args)?;
    setup::run(root)?;
    firmware::build_for_children(root)?;
    if options.from_scratch {
        return pipeline(root, &options);
    }
    verify_manifest(root)?;
    main_job(root, &options)
}

/// The main job on the shipped weights: per task, vanilla ACT against the
/// adaptive selector (f32 and q8 on the host), the `fixed_k<N>_te` frontier,
/// a short MCU-in-the-loop set, then each adaptive row against its matched
/// frontier point, the table and the plots, all under target/run/.
fn main_job(root: &Path, o: &RunOptions) -> Result<()> {
    let s = |x: &str| x.to_string();
    let tasks: Vec<&str> = if o.task == "all" { TASKS.to_vec() } else { vec![o.task.as_str()] };
    let out_root = root.join("target").join("run");
    let mut ran = Vec::new();
    for task in tasks {
        let act = root.join("weights").join("act").join(task);
        let f32_image = root.join("weights").join("selector").join(format!("{task}.f32.ksel"));
        let q8_image = root.join("weights").join("selector").join(format!("{task}.q8.ksel"));
        let missing: Vec<String> = [act.join("model.safetensors"), f32_image.clone(), q8_image.clone()]
            .iter()
            .filter(|p| !p.exists())
            .map(|p| p.strip_prefix(root).unwrap_or(p).display().to_string())
            .collect();
        if !missing.is_empty() {
            println!("xtask run: {task}: skipped, not shipped: {}", missing.join(", "));
            continue;
        }
        let dir = out_root.join(task);
        // A fresh comparison, not a merge into an old one.
        let _dir = fresh_folder(&dir)?;
        let eval = dir.join("eval.json");
        let d = |p: &Path| p.display().to_string();
        // The ensembled selector, where one is shipped for the task.
        let te_image = root.join("weights").join("selector").join(format!("{task}.te.f32.ksel"));
        let mut policies = format!("fixed_k100,adaptive_f32={},adaptive_q8={}", d(&f32_image), d(&q8_image));
        if te_image.exists() {
            policies.push_str(&format!(",adaptive_te={}", d(&te_image)));
        }
        let eval_run = |policies: String, episodes: usize| {
            harness(&[
                s("eval"),
                s("--task"),
                s(task),
                s("--act"),
                d(&act),
                s("--policies"),
                policies,
                s("--episodes"),
                episodes.to_string(),
                s("--out"),
                d(&eval),
            ])
        };
        eval_run(policies, o.episodes)?;
        // Temporal ensembling queries ACT every step (about 12 s per episode
        // on 2 cores), so it runs on the first --te-episodes seeds only.
        if o.te_episodes > 0 {
            eval_run(s("temporal_ensemble"), o.te_episodes)?;
        }
        // The matched frontier: ensembled execution re-queried every N
        // steps, on the same seeds, so each adaptive row meets the cheapest
        // rule with at least its queries.
        let rules: Vec<String> = FRONTIER_N.iter().map(|n| format!("fixed_k{n}_te")).collect();
        eval_run(rules.join(","), o.episodes)?;
        let flash = dir.join("flash.f32.bin");
        mcu_tool(&["flash-image", "--weights", &d(&f32_image), "--out", &d(&flash)])?;
        harness(&[
            s("eval"),
            s("--task"),
            s(task),
            s("--act"),
            d(&act),
            s("--policies"),
            format!("adaptive_mcu={}", d(&flash)),
            s("--episodes"),
            (o.episodes / 10).max(1).to_string(),
            s("--out"),
            d(&eval),
        ])?;
        ran.push(task);
    }
    if ran.is_empty() {
        bail!("no task has shipped ACT and selector weights (weights/act/<task>, weights/selector/<task>.{{f32,q8}}.ksel); `cargo xtask run --from-scratch --preset smoke` runs the whole pipeline on a tiny configuration");
    }
    let results = out_root.display().to_string();
    for task in &ran {
        let eval = out_root.join(task).join("eval.json");
        print_comparison(&eval)?;
        println!("xtask run: {task}: each adaptive row against its matched frontier point");
        harness(&[s("frontier"), s("--eval"), eval.display().to_string()])?;
    }
    harness(&[s("table"), s("--results"), results.clone()])?;
    // Every task's plots anew; plot itself writes the folder (and locks it).
    drop(fresh_folder(&out_root.join("plots"))?);
    harness(&[s("plot"), s("--results"), results.clone(), s("--out"), format!("{results}/plots")])?;
    println!("xtask run: done ({}); results and plots in {results}", ran.join(", "));
    Ok(())
}

/// Prints each policy of an eval file against temporal ensembling: success
/// with its episodes, ACT queries per episode, and the queries as a share of
/// TE's.
fn print_comparison(eval: &Path) -> Result<()> {
    let doc: serde_json::Value = read_json(eval, "an eval file")?;
    let policies = doc["policies"].as_object().with_context(|| format!("{}: no policies", eval.display()))?;
    let queries = |p: &serde_json::Value| p["mean_act_queries"].as_f64();
    let te = policies.get("temporal_ensemble").and_then(queries);
    println!("xtask run: {} against temporal ensembling", doc["task"].as_str().unwrap_or("?"));
    for (name, p) in policies {
        let field = |key: &str| {
            p[key].as_f64().with_context(|| format!("{}: policy {name} has no number {key}", eval.display()))
        };
        let (n, k, q) = (field("episodes")?, field("successes")?, field("mean_act_queries")?);
        let (lo, hi) = match p["wilson95"].as_array().map(Vec::as_slice) {
            Some([lo, hi]) => (lo.as_f64(), hi.as_f64()),
            _ => (None, None),
        };
        let (Some(lo), Some(hi)) = (lo, hi) else {
            bail!("{}: policy {name} has no wilson95 pair", eval.display());
        };
        let share = te.map_or(String::new(), |t| format!(", {:.1} % of TE's queries", 100.0 * q / t));
        println!(
            "  {name:>24}: {k}/{n} ({:.1} %, Wilson 95% [{:.1}, {:.1}]), {q:.1} ACT queries/episode{share}",
            100.0 * k / n.max(1.0),
            100.0 * lo,
            100.0 * hi
        );
    }
    Ok(())
}
