//! `bench act`: ACT's inference latency at batch 1 and 8 and its training
//! step, per preset, on random inputs.
//!
//! Two modes:
//! * by default, each measure is the median of `--reps` repetitions after a
//!   warm-up, written to `--out` (`results/bench/act.json`);
//! * `--serve` builds every preset once, prints their shapes as one JSON
//!   line, then times one repetition per command read from stdin
//!   (`PRESET infer1|infer8|train`, answered with the milliseconds; `quit`
//!   or the end of input stops). `cargo xtask bench-peers` drives it and
//!   its PyTorch peer this way, alternating the two sides repetition by
//!   repetition, so that this machine's drift hits both alike.

use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::time::Instant;

use crate::act::{train, ActConfig, ActPolicy, Normalization, Preset};
use anyhow::{bail, ensure, Context, Result};
use serde::Serialize;
use tch::{Device, Kind, Tensor};

use crate::act::kernels::ActKernels;
use crate::machine::load_average_1min;
use guarded_io::Output;

/// What `bench act` measures.
#[derive(Debug, Clone)]
pub struct ActBenchOptions {
    /// Presets to measure (names or TOML paths).
    pub presets: Vec<String>,
    /// Timed repetitions per measurement (after one warm-up; the median is reported).
    pub reps: usize,
    /// libtorch intra-op threads.
    pub threads: i32,
    /// Output JSON file.
    pub out: PathBuf,
    /// Replace an existing `out`.
    pub replace: bool,
    /// Time single repetitions on command from stdin (see the module docs)
    /// instead of writing `out`.
    pub serve: bool,
    /// The kernels ACT's inference runs on (a `--serve` command may name others).
    pub kernels: ActKernels,
}

/// Timed training steps at d_model >= 512 (about 8 s each here).
const PAPER_TRAIN_REPS: usize = 5;

/// One preset's measurements (the timings are `null` in `--serve`'s
/// shapes line).
#[derive(Debug, Serialize)]
struct ActBench {
    preset: String,
    image: [i64; 2],
    image_tokens: i64,
    parameters: i64,
    inference_batch1_ms: Option<f64>,
    inference_batch8_ms: Option<f64>,
    train_step_ms: Option<f64>,
    /// Floating-point operations of one inference at batch 1 and 8
    /// ([`ActConfig::inference_flops`]).
    inference_flops: [f64; 2],
    train_batch_size: usize,
    /// Timed training steps (the PyTorch peer times as many).
    train_reps: usize,
    /// The architecture (`cargo xtask bench-peers` builds it in PyTorch).
    model: ActConfig,
    lr: f64,
    weight_decay: f64,
}

/// The file `bench act` writes.
#[derive(Serialize)]
struct Report {
    threads: i32,
    /// The numerics the timings ran under.
    numerics: crate::numerics::Fingerprint,
    cpus: usize,
    /// Load average when the run started (`null` off Linux).
    load_average_1min_at_start: Option<f64>,
    /// glibc's malloc policy (`retained` unless `HOST_HARNESS_MALLOC=system`;
    /// see `host_harness::malloc`).
    malloc: crate::malloc::MallocPolicy,
    reps: usize,
    /// One core's measured f32 peak (`machine::f32_peak_gflops`).
    f32_peak_gflops: Option<f64>,
    presets: Vec<ActBench>,
}

/// What one repetition runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Measure {
    /// One decision at batch 1.
    Infer1,
    /// One decision at batch 8.
    Infer8,
    /// One AdamW training step at the preset's batch size.
    Train,
}

impl Measure {
    fn parse(word: &str) -> Result<Self> {
        Ok(match word {
            "infer1" => Measure::Infer1,
            "infer8" => Measure::Infer8,
            "train" => Measure::Train,
            other => bail!("unknown measure {other:?}: use infer1, infer8 or train"),
        })
    }
}

/// One preset's model, inputs and optimiser, ready to time.
struct Case {
    name: String,
    preset: Preset,
    policy: ActPolicy,
    parameters: i64,
    /// qpos [1, 14] and images [1, H, W, 3].
    single: (Tensor, Tensor),
    /// qpos [8, 14] and images [8, H, W, 3].
    eight: (Tensor, Tensor),
    batch: train::Batch,
    opt: train::AdamW,
    train_reps: usize,
}

impl Case {
    fn new(name: &str, reps: usize, kernels: ActKernels) -> Result<Self> {
        let preset = Preset::load(name)?;
        let m = preset.model.clone();
        tch::manual_seed(0);
        let policy = ActPolicy::new(&m, Normalization::identity(), Device::Cpu)?.with_kernels(kernels);
        let parameters = policy.var_store().trainable_variables().iter().map(|t| t.numel() as i64).sum();
        let inputs = |b: i64| {
            (
                Tensor::randn([b, 14], (Kind::Float, Device::Cpu)),
                Tensor::randint(256, [b, m.image_height, m.image_width, 3], (Kind::Uint8, Device::Cpu)),
            )
        };
        let bsz = preset.train.batch_size as i64;
        let (qpos, images) = inputs(bsz);
        let batch = train::Batch {
            qpos,
            images,
            actions: Tensor::randn([bsz, m.chunk_size, 14], (Kind::Float, Device::Cpu)),
            is_pad: Tensor::zeros([bsz, m.chunk_size], (Kind::Bool, Device::Cpu)),
            noise: Tensor::randn([bsz, m.latent_dim], (Kind::Float, Device::Cpu)),
            samples: Vec::new(),
        };
        let opt = train::act_optimizer(&policy, &preset.train);
        let train_reps = if m.d_model >= 512 { reps.min(PAPER_TRAIN_REPS) } else { reps };
        Ok(Case {
            name: name.to_string(),
            single: inputs(1),
            eight: inputs(8),
            preset,
            policy,
            parameters,
            batch,
            opt,
            train_reps,
        })
    }

    /// Runs one repetition of `measure`.
    fn run(&mut self, measure: Measure) -> Result<()> {
        match measure {
            Measure::Infer1 => self.policy.infer(&self.single.0, &self.single.1).map(|_| ()),
            Measure::Infer8 => self.policy.infer(&self.eight.0, &self.eight.1).map(|_| ()),
            Measure::Train => {
                let terms = train::batch_loss(&self.policy, &self.batch, true)?;
                self.opt.backward_step(&terms.total);
                Ok(())
            }
        }
    }

    /// Writes `DIR/PRESET.b{1,8}.onnx` ([`crate::act::onnx::export`]) and,
    /// per batch, the inputs and libtorch's outputs as raw little-endian
    /// files (`.qpos.f32`, `.images.u8`, `.actions.f32`, `.memory.f32`), so
    /// that another runtime is checked on the same numbers it is timed on.
    fn export(&self, dir: &std::path::Path) -> Result<()> {
        // The folder is the peer benchmark's scratch (xtask names it): replaced.
        let out = Output::folder(dir).replace(true).open()?;
        for (batch, (qpos, images)) in [(1, &self.single), (8, &self.eight)] {
            let file = |ext: &str| format!("{}.b{batch}.{ext}", self.name);
            out.write_in(&file("onnx"), &crate::act::onnx::export(&self.policy, batch)?)?;
            let forward = tch::no_grad(|| self.policy.model().forward_inference(qpos, images, self.policy.kernels()))?;
            let f32_bytes = |t: &Tensor| -> Result<Vec<u8>> {
                let v = Vec::<f32>::try_from(t.to_kind(Kind::Float).contiguous().view(-1))?;
                Ok(v.iter().flat_map(|x| x.to_le_bytes()).collect())
            };
            out.write_in(&file("qpos.f32"), &f32_bytes(qpos)?)?;
            out.write_in(&file("actions.f32"), &f32_bytes(&forward.actions)?)?;
            out.write_in(&file("memory.f32"), &f32_bytes(&forward.memory)?)?;
            let pixels = Vec::<u8>::try_from(images.contiguous().view(-1))?;
            out.write_in(&file("images.u8"), &pixels)?;
        }
        Ok(())
    }

    /// Milliseconds of one repetition of `measure`.
    fn time_ms(&mut self, measure: Measure) -> Result<f64> {
        let start = Instant::now();
        self.run(measure)?;
        Ok(start.elapsed().as_secs_f64() * 1e3)
    }

    /// The median of `reps` repetitions after one warm-up: a hiccup of this
    /// machine moves a mean, not it.
    fn median_ms(&mut self, measure: Measure, reps: usize) -> Result<f64> {
        self.run(measure)?;
        let mut times = (0..reps).map(|_| self.time_ms(measure)).collect::<Result<Vec<f64>>>()?;
        times.sort_by(f64::total_cmp);
        let n = times.len();
        Ok(if n % 2 == 1 { times[n / 2] } else { (times[n / 2 - 1] + times[n / 2]) / 2.0 })
    }

    fn row(&self, timings: Option<[f64; 3]>) -> ActBench {
        let m = &self.preset.model;
        ActBench {
            preset: self.name.clone(),
            image: [m.image_height, m.image_width],
            image_tokens: m.image_tokens(),
            parameters: self.parameters,
            inference_batch1_ms: timings.map(|t| t[0]),
            inference_batch8_ms: timings.map(|t| t[1]),
            train_step_ms: timings.map(|t| t[2]),
            inference_flops: [m.inference_flops(1), m.inference_flops(8)],
            train_batch_size: self.preset.train.batch_size,
            train_reps: self.train_reps,
            model: m.clone(),
            lr: self.preset.train.lr,
            weight_decay: self.preset.train.weight_decay,
        }
    }
}

/// Runs `bench act`.
pub fn bench_act(args: &ActBenchOptions) -> Result<()> {
    ensure!(args.reps > 0, "--reps must be positive");
    let load_at_start = load_average_1min();
    tch::set_num_threads(args.threads);
    let numerics = crate::act::fingerprint::of(args.kernels);
    let peak = crate::machine::f32_peak_gflops();
    let report = |presets| Report {
        threads: args.threads,
        numerics: numerics.clone(),
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        load_average_1min_at_start: load_at_start,
        malloc: crate::malloc::in_force(),
        reps: args.reps,
        f32_peak_gflops: peak,
        presets,
    };
    let out = if args.serve { None } else { Some(Output::file(&args.out).replace(args.replace).open()?) };
    if args.serve {
        let mut cases =
            args.presets.iter().map(|name| Case::new(name, args.reps, args.kernels)).collect::<Result<Vec<_>>>()?;
        let shapes = serde_json::to_string(&report(cases.iter().map(|c| c.row(None)).collect()))?;
        return serve(&mut cases, &shapes, args.kernels);
    }
    let mut rows = Vec::new();
    for name in &args.presets {
        let mut case = Case::new(name, args.reps, args.kernels)?;
        let infer1 = case.median_ms(Measure::Infer1, args.reps)?;
        let infer8 = case.median_ms(Measure::Infer8, args.reps)?;
        let step = case.median_ms(Measure::Train, case.train_reps)?;
        let m = &case.preset.model;
        println!(
            "{name}: {}x{} ({} image tokens), {} parameters: inference {infer1:.1} ms (batch 1), {infer8:.1} ms (batch 8); training step {step:.0} ms (batch {})",
            m.image_height,
            m.image_width,
            m.image_tokens(),
            case.parameters,
            case.preset.train.batch_size
        );
        rows.push(case.row(Some([infer1, infer8, step])));
    }
    out.context("an output outside --serve")?.write_json(&report(rows))?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// What `--serve` reads.
const SERVE_COMMANDS: &str = "PRESET infer1|infer8|train [aten|onednn], PRESET export DIR, or quit";

/// `--serve`: prints `shapes`, then answers `PRESET MEASURE [KERNELS]`
/// lines with one repetition's milliseconds (under `KERNELS`, else
/// `kernels`) until `quit` or the end of input.
fn serve(cases: &mut [Case], shapes: &str, kernels: ActKernels) -> Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{shapes}")?;
    out.flush()?;
    for line in std::io::stdin().lock().lines() {
        let line = line.context("reading a command from stdin")?;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] => continue,
            ["quit"] => break,
            [preset, rest @ ..] if !rest.is_empty() => {
                let Some(case) = cases.iter_mut().find(|c| c.name == *preset) else {
                    bail!("unknown preset {preset:?} (serving {:?})", cases.iter().map(|c| &c.name).collect::<Vec<_>>())
                };
                match rest {
                    ["export", dir] => {
                        case.export(std::path::Path::new(dir))?;
                        writeln!(out, "exported")?;
                    }
                    [measure] => {
                        case.policy.set_kernels(kernels);
                        writeln!(out, "{:.6}", case.time_ms(Measure::parse(measure)?)?)?;
                    }
                    [measure, named] => {
                        let named = <ActKernels as clap::ValueEnum>::from_str(named, false)
                            .map_err(|e| anyhow::anyhow!("{named:?} is not a kernel choice: {e}"))?;
                        case.policy.set_kernels(named);
                        let ms = case.time_ms(Measure::parse(measure)?);
                        case.policy.set_kernels(kernels);
                        writeln!(out, "{:.6}", ms?)?;
                    }
                    _ => bail!("cannot read command {line:?}: use {SERVE_COMMANDS}"),
                }
                out.flush()?;
            }
            _ => bail!("cannot read command {line:?}: use {SERVE_COMMANDS}"),
        }
    }
    Ok(())
}
