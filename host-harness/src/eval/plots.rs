//! `host-harness plot`: the comparison figures, as PNG, from the
//! `results/<task>/eval.json` files.
//!
//! - `success.png`: success rate per task and policy with Wilson 95% bars
//!   (the paper's Figure 3).
//! - `k_heatmap_<task>.png`: k' by episode (rows) and decision (columns) for
//!   an adaptive policy (the paper's Figures 4 and 5).
//! - `k_by_stage_<task>.png`: the share of each k' among the decisions taken
//!   at each stage reward 0..4: do short chunks go to the contact phases?
//! - `pareto_<task>.png`: success (Wilson 95% bars) against ACT queries per
//!   episode, log x: the fixed-schedule families as lines, every other host
//!   policy as a point: what each policy's success costs in ACT queries.
//!
//! Under latency ([`write_latency`], the `<task>_d<d>.json` grid):
//! `pareto_<task>_d<d>.png` for each d, and `success_vs_d_<task>.png`, each
//! policy's success (Wilson 95% bars) against d.

use std::path::{Path, PathBuf};

use selector_core::Execution;

use super::frontier;
use super::schema::{EpisodeRecord, EvalDoc};
use crate::policy::Policy;
use anyhow::{bail, Result};
use guarded_io::Output;
use plotters::prelude::*;

/// Where the font comes from: Debian's fonts-dejavu-core (`cargo xtask setup`
/// installs it). plotters' ab_glyph text needs the bytes of one font.
const FONT_FILE: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

fn register_font() -> Result<()> {
    static DONE: std::sync::OnceLock<std::result::Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        let bytes = std::fs::read(FONT_FILE)
            .map_err(|e| format!("cannot read the plot font {FONT_FILE} ({e}); install fonts-dejavu-core"))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{FONT_FILE} is not a usable font"))
    })
    .clone()
    .map_err(anyhow::Error::msg)
}

/// One task's evaluation file.
struct TaskResults {
    task: String,
    doc: EvalDoc,
}

fn load(path: &Path) -> Result<TaskResults> {
    let doc = EvalDoc::load(path)?;
    Ok(TaskResults { task: doc.task.clone(), doc })
}

/// Writes every figure for the eval files given; returns the PNG paths.
///
/// # Errors
/// Fails on an unreadable eval file, a missing font or a drawing error.
pub fn write_all(eval_files: &[PathBuf], out: &Output) -> Result<Vec<PathBuf>> {
    if eval_files.is_empty() {
        bail!("no eval.json files to plot");
    }
    register_font()?;
    let tasks: Vec<TaskResults> = eval_files.iter().map(|p| load(p)).collect::<Result<_>>()?;
    // Each figure is drawn to a temporary file and renamed into `out`.
    let figure = |name: String, draw: &dyn Fn(&Path) -> Result<PathBuf>| -> Result<PathBuf> {
        out.write_in_with(&name, |tmp| draw(tmp).map(drop))?;
        Ok(out.path().join(name))
    };
    let mut written = vec![figure("success.png".into(), &|p| success_bars(&tasks, p))?];
    for t in &tasks {
        written.push(figure(format!("pareto_{}.png", t.task), &|p| pareto(t, p))?);
    }
    for t in &tasks {
        let found = ["adaptive_f32", "adaptive_q8", "adaptive_mcu"]
            .into_iter()
            .find_map(|p| t.doc.policies.get(p).map(|s| (p, &s.per_episode)));
        let Some((adaptive, episodes)) = found else { continue };
        written.push(figure(format!("k_heatmap_{}.png", t.task), &|p| k_heatmap(&t.task, adaptive, episodes, p))?);
        written.push(figure(format!("k_by_stage_{}.png", t.task), &|p| k_by_stage(&t.task, adaptive, episodes, p))?);
    }
    Ok(written)
}

/// Writes the latency grid's figures for the `<task>_d<d>.json` files in
/// `dir`; returns the PNG paths.
///
/// # Errors
/// As [`write_all`], or no grid file in `dir`.
pub fn write_latency(dir: &Path, out: &Output) -> Result<Vec<PathBuf>> {
    register_font()?;
    let mut grid: std::collections::BTreeMap<String, Vec<(usize, EvalDoc)>> = Default::default();
    for (task, d, path) in super::latency_grid::grid_files(dir)? {
        grid.entry(task).or_default().push((d, EvalDoc::load(&path)?));
    }
    let mut written = Vec::new();
    for (task, files) in &grid {
        for (d, doc) in files {
            let name = format!("pareto_{task}_d{d}.png");
            let t = TaskResults { task: format!("{task} at d = {d}"), doc: doc.clone() };
            out.write_in_with(&name, |tmp| pareto(&t, tmp).map(drop))?;
            written.push(out.path().join(name));
        }
        let name = format!("success_vs_d_{task}.png");
        out.write_in_with(&name, |tmp| success_vs_d(task, files, tmp).map(drop))?;
        written.push(out.path().join(name));
    }
    Ok(written)
}

/// Each policy's success (Wilson 95% bars) against the latency d.
fn success_vs_d(task: &str, files: &[(usize, EvalDoc)], path: &Path) -> Result<PathBuf> {
    let mut names: Vec<&str> = Vec::new();
    for (_, doc) in files {
        for name in doc.ordered_policies() {
            if !names.contains(&name) {
                names.push(name);
            }
        }
    }
    let d_max = files.iter().map(|(d, _)| *d).max().unwrap_or(1).max(1) as f64;
    let root = BitMapBackend::new(path, (1000, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{task}: success against latency d"), ("sans-serif", 20))
        .margin(16)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(-0.5f64..d_max + 0.5, 0f64..100f64)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("d: control steps from a query to its chunk's arrival")
        .y_desc("success % (Wilson 95%)")
        .draw()
        .map_err(draw_err)?;
    for (j, name) in names.iter().enumerate() {
        let color = Palette99::pick(j).to_rgba();
        // Points spread a little around each d so the bars do not overlap.
        let offset = (j as f64 - names.len() as f64 / 2.0) * 0.06;
        let points: Vec<(f64, f64, f64, f64)> = files
            .iter()
            .filter_map(|(d, doc)| {
                let p = doc.policies.get(*name)?;
                Some((*d as f64 + offset, 100.0 * p.success_rate, 100.0 * p.wilson95[0], 100.0 * p.wilson95[1]))
            })
            .collect();
        let line: Vec<(f64, f64)> = points.iter().map(|p| (p.0, p.1)).collect();
        chart
            .draw_series(LineSeries::new(line, color.stroke_width(2)))
            .map_err(draw_err)?
            .label(name.to_string())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        for &(x, rate, lo, hi) in &points {
            chart
                .draw_series(std::iter::once(PathElement::new(vec![(x, lo), (x, hi)], color.mix(0.5))))
                .map_err(draw_err)?;
            chart.draw_series(std::iter::once(Circle::new((x, rate), 3, color.filled()))).map_err(draw_err)?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerLeft)
        .label_font(("sans-serif", 11))
        .draw()
        .map_err(draw_err)?;
    root.present().map_err(draw_err)?;
    Ok(path.to_path_buf())
}

fn draw_err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("drawing failed: {e}")
}

/// Grouped bars: one group per task, one bar per policy, Wilson 95% whiskers.
/// Of the fixed rules only vanilla ACT (`fixed_k100`) and the adaptive rows'
/// matched frontier points get bars; the whole frontier is in the Pareto plots.
fn success_bars(tasks: &[TaskResults], path: &Path) -> Result<PathBuf> {
    let matched: Vec<String> =
        tasks.iter().flat_map(|t| frontier::matched_all(&t.doc)).filter_map(|(_, m)| m.ok().map(|m| m.rule)).collect();
    let drawn = |name: &str| name == "fixed_k100" || matched.iter().any(|m| m == name) || !is_fixed(name);
    let names: Vec<String> = {
        let mut all: Vec<String> = Vec::new();
        for t in tasks {
            for p in t.doc.ordered_policies() {
                if drawn(p) && !all.iter().any(|a| a == p) {
                    all.push(p.to_string());
                }
            }
        }
        all
    };
    let n = names.len().max(1);
    let width = (260 * (tasks.len() + LEGEND_BAND)).max(640) as u32;
    let root = BitMapBackend::new(path, (width, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Success rate (Wilson 95% interval)", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        // The empty band right of the last task holds the legend, off the bars.
        .build_cartesian_2d(0f64..(tasks.len() + LEGEND_BAND) as f64, 0f64..100f64)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .y_desc("success %")
        .x_labels((tasks.len() + LEGEND_BAND) * 2 + 1)
        .x_label_formatter(&|x| {
            let i = x.floor() as usize;
            let centred = (x - x.floor() - 0.5).abs() < 1e-9;
            if centred && i < tasks.len() {
                tasks[i].task.trim_start_matches("sim_").to_string()
            } else {
                String::new()
            }
        })
        .draw()
        .map_err(draw_err)?;
    let bar = 0.8 / n as f64;
    for (j, name) in names.iter().enumerate() {
        let color = Palette99::pick(j).to_rgba();
        let mut first = true;
        for (i, t) in tasks.iter().enumerate() {
            let Some(p) = t.doc.policies.get(name) else { continue };
            let (rate, lo, hi) = (p.success_rate, p.wilson95[0], p.wilson95[1]);
            let x0 = i as f64 + 0.1 + j as f64 * bar;
            let series = chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x0, 0.0), (x0 + bar * 0.9, 100.0 * rate)],
                    color.filled(),
                )))
                .map_err(draw_err)?;
            if first {
                series
                    .label(name.clone())
                    .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], color.filled()));
                first = false;
            }
            let xm = x0 + bar * 0.45;
            chart
                .draw_series(std::iter::once(PathElement::new(vec![(xm, 100.0 * lo), (xm, 100.0 * hi)], BLACK)))
                .map_err(draw_err)?;
        }
    }
    draw_legend(&mut chart)?;
    root.present().map_err(draw_err)?;
    Ok(path.to_path_buf())
}

/// Success against ACT queries per episode (log x): the two fixed-schedule
/// families (`fixed_k<N>` plain, `fixed_k<N>_te` ensembled) as lines with
/// their N at each point, every other policy (selectors, temporal
/// ensembling, cut rules) as a labelled point; each with its Wilson 95% bar.
/// MCU rows repeat their host rows on fewer episodes and are left out.
fn pareto(t: &TaskResults, path: &Path) -> Result<PathBuf> {
    let families = [
        ("fixed_k<N> (plain)", frontier::rules(&t.doc, Execution::Plain), RGBColor(90, 90, 160)),
        ("fixed_k<N>_te (ensembled)", frontier::rules(&t.doc, Execution::Ensembled), RGBColor(220, 120, 20)),
    ];
    let points: Vec<(&str, f64, f64, f64, f64)> = t
        .doc
        .ordered_policies()
        .into_iter()
        .filter(|name| !name.starts_with("adaptive_mcu"))
        .filter(|name| !is_fixed(name))
        .filter_map(|name| {
            let p = t.doc.policies.get(name)?;
            let q = p.mean_act_queries?.max(1.0);
            Some((name, q, 100.0 * p.success_rate, 100.0 * p.wilson95[0], 100.0 * p.wilson95[1]))
        })
        .collect();
    let rule_queries = families.iter().flat_map(|f| f.1.iter().map(|r| r.queries));
    let x_max = points.iter().map(|p| p.1).chain(rule_queries).fold(10.0, f64::max) * 2.0;
    let root = BitMapBackend::new(path, (1000, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{}: success against ACT queries per episode", t.task), ("sans-serif", 20))
        .margin(16)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d((1f64..x_max).log_scale(), 0f64..100f64)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("ACT queries per episode (log)")
        .y_desc("success % (Wilson 95%)")
        .draw()
        .map_err(draw_err)?;
    for (label, rules, color) in &families {
        if rules.is_empty() {
            continue;
        }
        let color = *color;
        let line: Vec<(f64, f64)> = rules.iter().map(|r| (r.queries.max(1.0), 100.0 * r.success_rate)).collect();
        chart
            .draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))
            .map_err(draw_err)?
            .label(*label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        for (r, &(q, rate)) in rules.iter().zip(&line) {
            let (lo, hi) = (100.0 * r.wilson95[0], 100.0 * r.wilson95[1]);
            chart
                .draw_series(std::iter::once(PathElement::new(vec![(q, lo), (q, hi)], color.mix(0.4))))
                .map_err(draw_err)?;
            let point = EmptyElement::at((q, rate))
                + Circle::new((0, 0), 3, color.filled())
                + Text::new(r.k.to_string(), (4, 4), ("sans-serif", 11).into_font().color(&color));
            chart.draw_series(std::iter::once(point)).map_err(draw_err)?;
        }
    }
    for (j, &(name, q, rate, lo, hi)) in points.iter().enumerate() {
        let color = Palette99::pick(j).to_rgba();
        chart.draw_series(std::iter::once(PathElement::new(vec![(q, lo), (q, hi)], color))).map_err(draw_err)?;
        // Labels alternate sides so that neighbours overlap less.
        let dx = if j % 2 == 0 { 7 } else { -7 - 7 * name.len() as i32 };
        let point = EmptyElement::at((q, rate))
            + Circle::new((0, 0), 5, color.filled())
            + Text::new(name.to_string(), (dx, -7), ("sans-serif", 12).into_font());
        chart.draw_series(std::iter::once(point)).map_err(draw_err)?;
    }
    if families.iter().any(|f| !f.1.is_empty()) {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(draw_err)?;
    }
    root.present().map_err(draw_err)?;
    Ok(path.to_path_buf())
}

/// Width, in tasks, of the success chart's band for the legend (whole, so
/// the ticks stay at the task centres).
const LEGEND_BAND: usize = 1;

/// An episode's k' per decision and stage reward per decision.
fn decisions(episode: &EpisodeRecord) -> (Vec<u64>, Vec<u64>) {
    (episode.ks.iter().map(|&k| k.into()).collect(), episode.decision_stages.iter().map(|&s| s.into()).collect())
}

/// The legend box both per-series charts use.
fn draw_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
) -> Result<()> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(draw_err)
}

/// Colour of a chunk length: short chunks dark, full chunks light.
fn k_color(k: u64) -> RGBColor {
    let t = (k.min(100) as f64) / 100.0;
    ViridisRGB::get_color(t)
}

/// Rows: episodes (at most 60); columns: decisions (at most 80).
fn k_heatmap(task: &str, policy: &str, episodes: &[EpisodeRecord], path: &Path) -> Result<PathBuf> {
    let rows: Vec<Vec<u64>> = episodes.iter().take(60).map(|e| decisions(e).0).collect();
    let cols = rows.iter().map(Vec::len).max().unwrap_or(1).clamp(1, 80);
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{task}: k' per decision ({policy}; dark = short chunk)"), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(0..cols, 0..rows.len().max(1))
        .map_err(draw_err)?;
    chart.configure_mesh().disable_mesh().x_desc("decision").y_desc("episode").draw().map_err(draw_err)?;
    chart
        .draw_series(rows.iter().enumerate().flat_map(|(r, ks)| {
            ks.iter()
                .take(cols)
                .enumerate()
                .map(move |(c, &k)| Rectangle::new([(c, r), (c + 1, r + 1)], k_color(k).filled()))
        }))
        .map_err(draw_err)?;
    root.present().map_err(draw_err)?;
    Ok(path.to_path_buf())
}

/// Stacked shares of each k' among the decisions taken at each stage reward.
fn k_by_stage(task: &str, policy: &str, episodes: &[EpisodeRecord], path: &Path) -> Result<PathBuf> {
    let mut ks: Vec<u64> = Vec::new();
    let mut counts = [[0usize; 101]; 5];
    for e in episodes {
        let (k, stage) = decisions(e);
        for (&k, &s) in k.iter().zip(&stage) {
            counts[s.min(4) as usize][k.min(100) as usize] += 1;
            if !ks.contains(&k) {
                ks.push(k);
            }
        }
    }
    ks.sort_unstable();
    let root = BitMapBackend::new(path, (760, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{task}: k' by stage reward ({policy})"), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(50)
        .build_cartesian_2d(0f64..5f64, 0f64..100f64)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_desc("stage reward at the decision (n decisions)")
        .y_desc("share of decisions %")
        .x_labels(11)
        .x_label_formatter(&|x| {
            let s = x.floor() as usize;
            if (x - x.floor() - 0.5).abs() < 1e-9 && s < 5 {
                format!("{s} (n={})", counts[s].iter().sum::<usize>())
            } else {
                String::new()
            }
        })
        .draw()
        .map_err(draw_err)?;
    for &k in &ks {
        let color = k_color(k);
        let mut first = true;
        for (s, row) in counts.iter().enumerate() {
            let total = row.iter().sum::<usize>();
            if total == 0 {
                continue;
            }
            let below: usize = ks.iter().take_while(|&&other| other < k).map(|&o| row[o as usize]).sum();
            let (y0, y1) =
                (100.0 * below as f64 / total as f64, 100.0 * (below + row[k as usize]) as f64 / total as f64);
            let series = chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(s as f64 + 0.15, y0), (s as f64 + 0.85, y1)],
                    color.filled(),
                )))
                .map_err(draw_err)?;
            if first {
                series
                    .label(format!("k' = {k}"))
                    .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], color.filled()));
                first = false;
            }
        }
    }
    draw_legend(&mut chart)?;
    root.present().map_err(draw_err)?;
    Ok(path.to_path_buf())
}

/// True for the fixed schedules (`fixed_k<N>[_te]`).
fn is_fixed(name: &str) -> bool {
    Policy::parse(name).is_ok_and(|p| p.traits().fixed_k.is_some())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small eval file gives the three figures as non-trivial PNGs.
    #[test]
    fn plots_are_written() {
        use crate::eval::schema::PolicyIdentity;
        let dir = std::env::temp_dir().join(format!("hh-plots-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let episode = |seed: u64, ks: Vec<u16>, stages: Vec<u8>| EpisodeRecord {
            seed,
            max_reward: 4,
            success: true,
            held_success: true,
            queries: ks.len(),
            steps: 400,
            steps_to_success: Some(300),
            ks,
            decision_stages: stages,
            targets_hash: 0,
            act_samples: None,
            starved_steps: 0,
            late_choices: 0,
        };
        let mut doc = EvalDoc::new("sim_transfer_cube_scripted", 1);
        doc.set_policy("fixed_k100", vec![episode(1, vec![100], vec![0])], PolicyIdentity::default(), None);
        doc.set_policy(
            "adaptive_f32",
            vec![episode(1, vec![100, 30, 1, 1, 50], vec![0, 1, 2, 3, 3]), episode(2, vec![70, 90], vec![0, 4])],
            PolicyIdentity::default(),
            None,
        );
        let file = dir.join("eval.json");
        std::fs::write(&file, doc.to_text().unwrap()).unwrap();
        let out = Output::folder(&dir.join("plots")).open().unwrap();
        let written = write_all(&[file], &out).unwrap();
        // success.png, the k' heatmap, the k' by stage plot and the Pareto plot.
        assert_eq!(written.len(), 4);
        assert!(written.iter().any(|p| p.ends_with("pareto_sim_transfer_cube_scripted.png")), "{written:?}");
        for p in written {
            let len = std::fs::metadata(&p).unwrap().len();
            assert!(len > 2000, "{} is only {len} bytes", p.display());
        }
        assert!(write_all(&[], &out).is_err());
    }
}
