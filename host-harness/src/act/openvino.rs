//! ACT's inference graph on OpenVINO's CPU plugin (`--act-kernels openvino`).
//!
//! The policy's network is exported by this project ([`super::onnx`]), read
//! by OpenVINO from memory and compiled once per batch size, in f32
//! (`INFERENCE_PRECISION_HINT`), with this process's thread count and one
//! stream. Each compiled batch is checked against libtorch (ATen's kernels)
//! on a fixed input before it runs: the largest difference of the normalised
//! actions and of the encoder memory must stay within [`CHECK_TOLERANCE`].
//! Training keeps libtorch; a policy whose weights change drops its
//! compiled graphs ([`super::ActPolicy::var_store_mut`]).
//!
//! OpenVINO picks its instruction set itself (AVX2 here, AVX-512 or AMX
//! elsewhere), so its bits are the CPU's: the fingerprint records the
//! version and an OpenVINO probe, and pairs only on the same CPU flags.
//!
//! The libraries come from OpenVINO's pinned wheel, which `cargo xtask
//! setup` extracts into `.deps/openvino` (`KSEL_OPENVINO_DIR` overrides).

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::OnceLock;

use anyhow::{anyhow, bail, ensure, Context, Result};
use openvino::{CompiledModel, Core, DeviceType, ElementType, InferRequest, RwPropertyKey, Shape, Tensor as OvTensor};
use tch::{Kind, Tensor};

use super::config::STATE_DIM;
use super::kernels::ActKernels;
use super::model::InferenceForward;
use super::policy::ActPolicy;

/// Largest difference from libtorch's outputs (normalised units) a compiled
/// graph may show on the check input (measured: at most 5.2e-6).
pub const CHECK_TOLERANCE: f32 = 5e-5;

/// The C API library inside the OpenVINO folder.
const C_LIBRARY: &str = "libopenvino_c.so.2650";

/// The folder holding OpenVINO's libraries: `KSEL_OPENVINO_DIR`, else the
/// `.deps/openvino` that setup installs.
pub fn library_dir() -> Result<PathBuf> {
    if let Some(dir) = std::env::var_os("KSEL_OPENVINO_DIR") {
        return Ok(PathBuf::from(dir));
    }
    option_env!("OPENVINO_DIR").map(PathBuf::from).ok_or_else(|| {
        anyhow!("OpenVINO's folder is unknown: set KSEL_OPENVINO_DIR or build through cargo (.cargo/config.toml)")
    })
}

/// Loads OpenVINO's C API once per process.
fn load_library() -> Result<()> {
    static LOADED: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    LOADED
        .get_or_init(|| {
            let path = library_dir().map_err(|e| e.to_string())?.join(C_LIBRARY);
            if !path.is_file() {
                return Err(format!(
                    "{} is missing: run `cargo xtask setup` (it installs .deps/openvino)",
                    path.display()
                ));
            }
            openvino_sys::library::load_from(&path).map_err(|e| format!("cannot load {}: {e}", path.display()))
        })
        .clone()
        .map_err(|e| anyhow!(e))
}

/// OpenVINO's build number (loads the library).
///
/// # Errors
/// The library is missing or does not load.
pub fn version() -> Result<String> {
    load_library()?;
    Ok(openvino::version().build_number)
}

/// One compiled batch size: the model and its request.
struct Compiled {
    /// Kept alive beside its request.
    _model: CompiledModel,
    request: InferRequest,
}

/// ACT's inference on OpenVINO for one policy: a graph per batch size.
pub struct OpenVinoAct {
    core: Core,
    threads: i32,
    batches: HashMap<i64, Compiled>,
}

impl std::fmt::Debug for OpenVinoAct {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut batches: Vec<_> = self.batches.keys().collect();
        batches.sort();
        f.debug_struct("OpenVinoAct").field("threads", &self.threads).field("batches", &batches).finish()
    }
}

impl OpenVinoAct {
    /// A runtime with `threads` inference threads (nothing compiled yet).
    ///
    /// # Errors
    /// The library is missing or the core cannot start.
    pub fn new(threads: i32) -> Result<Self> {
        ensure!(threads >= 1, "OpenVINO needs at least one thread, got {threads}");
        load_library()?;
        let mut core = Core::new().map_err(ov("starting its core"))?;
        let cpu = DeviceType::CPU;
        for (key, value) in [
            (RwPropertyKey::HintInferencePrecision, "f32".to_string()),
            (RwPropertyKey::InferenceNumThreads, threads.to_string()),
            (RwPropertyKey::NumStreams, "1".to_string()),
            (RwPropertyKey::HintPerformanceMode, "LATENCY".to_string()),
        ] {
            core.set_property(&cpu, &key, &value).map_err(|e| anyhow!("OpenVINO refused {key:?} = {value}: {e}"))?;
        }
        Ok(OpenVinoAct { core, threads, batches: HashMap::new() })
    }

    /// [`super::ActModel::forward_inference`] on OpenVINO: normalised qpos
    /// [B, 14] (f32), images [B, H, W, 3] u8 -> normalised actions
    /// [B, K, 14] and memory [B, 2 + N, d], f32 on the CPU. The first call
    /// at a batch size exports, compiles and checks its graph.
    ///
    /// # Errors
    /// Wrong shapes, a graph that fails its check, or an OpenVINO error.
    pub fn forward(&mut self, policy: &ActPolicy, qpos: &Tensor, images: &Tensor) -> Result<InferenceForward> {
        let config = policy.config();
        let (h, w) = (config.image_height, config.image_width);
        let b = qpos.size().first().copied().unwrap_or(0);
        ensure!(qpos.size() == [b, STATE_DIM] && b >= 1, "qpos must be [B, {STATE_DIM}], got {:?}", qpos.size());
        ensure!(images.size() == [b, h, w, 3], "images must be [{b}, {h}, {w}, 3], got {:?}", images.size());
        ensure!(images.kind() == Kind::Uint8, "images must be uint8, got {:?}", images.kind());
        if !self.batches.contains_key(&b) {
            let compiled = self.compile(policy, b)?;
            self.batches.insert(b, compiled);
        }
        let compiled = self.batches.get_mut(&b).expect("compiled above");
        run(&mut compiled.request, policy, qpos, images)
    }

    /// Exports, compiles and checks the graph for batch `b`.
    fn compile(&mut self, policy: &ActPolicy, b: i64) -> Result<Compiled> {
        let onnx = super::onnx::export(policy, b)?;
        // The ONNX model carries its weights, so the weights tensor is empty.
        let no_weights = OvTensor::new(ElementType::U8, &shape(&[0])?).map_err(ov("an empty weights tensor"))?;
        let model =
            self.core.read_model_from_buffer(&onnx, Some(&no_weights)).map_err(ov("reading the exported ACT"))?;
        let compiled = self.core.compile_model(&model, DeviceType::CPU).map_err(ov("compiling ACT for the CPU"))?;
        let mut request = compiled.create_infer_request().map_err(ov("creating an inference request"))?;
        let (qpos, images) = check_input(policy, b);
        // libtorch's own layers under OpenVINO are ATen's.
        let want = tch::no_grad(|| policy.model().forward_inference(&qpos, &images, ActKernels::Aten))?;
        let got = run(&mut request, policy, &qpos, &images)?;
        let difference = |a: &Tensor, b: &Tensor| -> f32 { (a - b).abs().max().double_value(&[]) as f32 };
        let check_difference = difference(&got.actions, &want.actions).max(difference(&got.memory, &want.memory));
        if !(check_difference <= CHECK_TOLERANCE) {
            bail!(
                "OpenVINO's ACT (batch {b}) differs from libtorch's by {check_difference:e} in normalised units, \
                 above the {CHECK_TOLERANCE:e} allowed; run without --act-kernels openvino"
            );
        }
        Ok(Compiled { _model: compiled, request })
    }
}

/// One inference on a compiled request.
fn run(request: &mut InferRequest, policy: &ActPolicy, qpos: &Tensor, images: &Tensor) -> Result<InferenceForward> {
    let config = policy.config();
    let b = qpos.size()[0];
    // Each input is copied once, from libtorch's memory into the request's
    // own input tensors (allocated with the request, at the graph's shapes).
    let q = qpos.to_kind(Kind::Float).to_device(tch::Device::Cpu).contiguous();
    let mut q_in = request.get_tensor("qpos").map_err(ov("the qpos tensor"))?;
    let q_dst = q_in.get_data_mut::<f32>().map_err(ov("the qpos tensor"))?;
    ensure!(q_dst.len() == q.numel(), "OpenVINO's qpos holds {} values, not {}", q_dst.len(), q.numel());
    q.copy_data(q_dst, q_dst.len());
    let pixels = images.to_device(tch::Device::Cpu).contiguous();
    let mut image_in = request.get_tensor("images").map_err(ov("the images tensor"))?;
    let image_dst = image_in.get_raw_data_mut().map_err(ov("the images tensor"))?;
    ensure!(
        image_dst.len() == pixels.numel(),
        "OpenVINO's images hold {} bytes, not {}",
        image_dst.len(),
        pixels.numel()
    );
    pixels.copy_data_u8(image_dst, image_dst.len());
    request.infer().map_err(ov("running ACT"))?;
    let output = |name: &str| -> Result<Tensor> {
        let t = request.get_tensor(name).map_err(ov("reading an output"))?;
        let dims: Vec<i64> = t.get_shape().map_err(ov("an output's shape"))?.get_dimensions().to_vec();
        let data = t.get_data::<f32>().map_err(ov("an output's data"))?;
        Ok(Tensor::from_slice(data).view(dims.as_slice()))
    };
    let (actions, memory) = (output("actions")?, output("memory")?);
    ensure!(actions.size() == [b, config.chunk_size, 14], "OpenVINO's actions are {:?}", actions.size());
    Ok(InferenceForward { actions, memory })
}

/// The fixed input every compiled graph is checked on: qpos in a normal
/// range and images covering 0..=255, the same for every run.
fn check_input(policy: &ActPolicy, b: i64) -> (Tensor, Tensor) {
    let config = policy.config();
    let q: Vec<f32> = (0..b * STATE_DIM).map(|i| (i as f32 * 0.37).sin()).collect();
    let n = b * config.image_height * config.image_width * 3;
    let pixels: Vec<u8> = (0..n).map(|i| ((i * 37 + i / 7) % 256) as u8).collect();
    let qpos = Tensor::from_slice(&q).view([b, STATE_DIM]);
    let images = Tensor::from_slice(&pixels).view([b, config.image_height, config.image_width, 3]);
    (qpos, images)
}

fn shape(dims: &[i64]) -> Result<Shape> {
    Shape::new(dims).map_err(|e| anyhow!("OpenVINO shape {dims:?}: {e}"))
}

/// Wraps an OpenVINO error with what was being done.
fn ov<E: std::fmt::Display>(what: &'static str) -> impl Fn(E) -> anyhow::Error {
    move |e| {
        let dir = library_dir().map_or_else(|_| "(unknown)".to_string(), |d| d.display().to_string());
        anyhow!(
            "OpenVINO: {what}: {e}. Its libraries and CPU plugin are read from {dir} (KSEL_OPENVINO_DIR, else the \
             .deps/openvino that `cargo xtask setup` installs): rerun setup, or point KSEL_OPENVINO_DIR at a whole \
             OpenVINO 2026.5 runtime folder (libraries .so.2650)"
        )
    }
}

/// Runs the probe network on OpenVINO: hashes its outputs on a fixed
/// smoke-size ACT with fixed weights (part of the fingerprint).
///
/// # Errors
/// OpenVINO is missing or fails.
pub fn probe_hash(threads: i32) -> Result<String> {
    let config = super::config::Preset::load("smoke")?.model;
    let policy = ActPolicy::new(&config, super::policy::Normalization::identity(), tch::Device::Cpu)?;
    tch::no_grad(|| {
        let mut vars: Vec<_> = policy.var_store().variables().into_iter().collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        for (i, (_, mut t)) in vars.into_iter().enumerate() {
            let n = t.numel() as i64;
            let fan = t.size().last().copied().unwrap_or(1).max(1) as f64;
            let values = Tensor::arange(n, (Kind::Float, tch::Device::Cpu)) * (0.61 + i as f64 * 0.013);
            t.copy_(&(values.sin() / fan.sqrt()).view(t.size().as_slice()));
        }
    });
    let mut runtime = OpenVinoAct::new(threads)?;
    let mut h = 0u64;
    for b in [1i64, 3] {
        let (qpos, images) = check_input(&policy, b);
        let out = runtime.forward(&policy, &qpos, &images).context("the OpenVINO probe")?;
        for t in [out.actions, out.memory] {
            let v: Vec<f32> = Vec::try_from(t.contiguous().view(-1))?;
            h = h.rotate_left(7) ^ crate::numerics::fnv1a(v.iter().flat_map(|x| x.to_bits().to_le_bytes()));
        }
    }
    Ok(format!("{h:016x}"))
}
