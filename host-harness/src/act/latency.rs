//! The latency d of a deployment, in control steps: ACT's forward time on
//! this machine, measured at one thread for each preset and runtime, plus
//! the time a chunk's real encoded bytes (the link's `Chunk` frame: the
//! selector's features and K x 14 f32 targets, postcard, CRC, COBS) take
//! on each link. A chunk computed from the observation at step t is first
//! usable at t + d, d = ceil((forward + link) / 20 ms) (see
//! `policy::chunk_loop`).

use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;
use tch::{Device, Kind, Tensor};

use super::config::Preset;
use super::policy::{ActPolicy, Normalization};
use crate::act::kernels::ActKernels;

/// One control step at 50 Hz, in milliseconds.
pub const CONTROL_STEP_MS: f64 = 20.0;

/// A link from the ACT host to the microcontroller.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Link {
    /// Its name.
    pub name: &'static str,
    /// Payload bytes per second it carries.
    pub bytes_per_s: f64,
    /// How the rate follows from the link.
    pub rate: &'static str,
}

/// The links the table covers.
pub const LINKS: [Link; 3] = [
    Link { name: "UART 115200", bytes_per_s: 11_520.0, rate: "8N1: 10 bits a byte" },
    Link { name: "UART 921600", bytes_per_s: 92_160.0, rate: "8N1: 10 bits a byte" },
    Link { name: "USB full speed", bytes_per_s: 1_216_000.0, rate: "bulk: 19 packets of 64 B a 1 ms frame" },
];

/// The control steps `ms` milliseconds take (a partial step is a whole one).
pub fn steps_of(ms: f64) -> usize {
    (ms / CONTROL_STEP_MS).ceil() as usize
}

/// One row of the table: a preset on a runtime over a link.
#[derive(Debug, Clone, Serialize)]
pub struct LatencyRow {
    /// ACT preset.
    pub preset: String,
    /// ACT's inference runtime (`--act-kernels`).
    pub runtime: String,
    /// Median forward time at one thread, ms (`None` when the runtime is unavailable).
    pub forward_ms: Option<f64>,
    /// Why the runtime could not be timed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unavailable: Option<String>,
    /// The link.
    pub link: String,
    /// The chunk frame's bytes on the wire.
    pub chunk_frame_bytes: usize,
    /// The frame's time on the link, ms.
    pub link_ms: f64,
    /// Control steps from query to arrival: ceil((forward + link) / 20 ms).
    pub latency_steps: Option<usize>,
}

/// The bytes of the link frame that carries `features` and `chunk` to the MCU.
///
/// # Errors
/// The frame does not encode (it exceeds the scratch space).
pub fn chunk_frame_bytes(features: &[f32], chunk: &[[f32; 14]]) -> Result<usize> {
    let actions: Vec<u8> = chunk.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
    frame_bytes_with(features, &actions)
}

/// The joint positions every timed query reads.
const QPOS: [f64; 14] = [0.1; 14];

/// An ACT and one observation: what is timed (the weights' values do not
/// change the time).
struct Subject<'a> {
    policy: &'a ActPolicy,
    qpos: [f64; 14],
    frame: Vec<u8>,
}

impl<'a> Subject<'a> {
    fn new(policy: &'a ActPolicy) -> Result<Self> {
        let m = policy.config();
        let pixels = m.image_height * m.image_width * 3;
        let frame = Vec::<u8>::try_from(Tensor::randint(256, [pixels], (Kind::Uint8, Device::Cpu)))?;
        Ok(Subject { policy, qpos: QPOS, frame })
    }

    /// One query's chunk and features.
    fn query(&self) -> Result<(Vec<[f32; 14]>, Vec<f32>)> {
        let inference = tch::no_grad(|| self.policy.infer_frames(&[self.qpos], &[&self.frame]))?;
        let chunk = inference.chunk(0).iter().map(|r| r.map(|v| v as f32)).collect();
        Ok((chunk, inference.features_of(0)))
    }

    /// The median forward time of `reps` queries after one warm-up, ms.
    fn median_ms(&self, reps: usize) -> Result<f64> {
        self.query()?;
        let mut times = (0..reps.max(1))
            .map(|_| {
                let start = Instant::now();
                self.query().map(|_| start.elapsed().as_secs_f64() * 1e3)
            })
            .collect::<Result<Vec<f64>>>()?;
        times.sort_by(f64::total_cmp);
        Ok(times[times.len() / 2])
    }
}

/// The link `eval --latency-steps auto` assumes, by its command-line name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LinkKind {
    /// A UART at 115,200 baud.
    Uart115200,
    /// A UART at 921,600 baud.
    #[default]
    Uart921600,
    /// USB full speed, bulk transfers.
    UsbFs,
}

impl LinkKind {
    /// The link's rate.
    pub fn link(self) -> Link {
        match self {
            LinkKind::Uart115200 => LINKS[0],
            LinkKind::Uart921600 => LINKS[1],
            LinkKind::UsbFs => LINKS[2],
        }
    }
}

/// The d of `policy` on this machine, this process's runtime and threads,
/// over `link`: the median of `reps` timed queries plus the link time of
/// its chunk frame. Returns d and how it was obtained, for the eval file.
///
/// # Errors
/// A failed query.
pub fn measured(policy: &ActPolicy, link: Link, reps: usize) -> Result<(usize, String)> {
    let subject = Subject::new(policy)?;
    let (chunk, features) = subject.query()?;
    let bytes = chunk_frame_bytes(&features, &chunk)?;
    let forward = subject.median_ms(reps)?;
    let link_ms = bytes as f64 / link.bytes_per_s * 1e3;
    let d = steps_of(forward + link_ms);
    let how = format!(
        "measured: {forward:.1} ms forward ({}, {} thread(s), median of {reps}) + {link_ms:.1} ms for the \
         {bytes}-byte chunk frame on {}",
        policy.kernels(),
        tch::get_num_threads(),
        link.name
    );
    Ok((d, how))
}

/// The table for `presets` on `runtimes`, `reps` timed queries each, at one
/// libtorch thread.
///
/// # Errors
/// An unknown preset, or a failed query on an available runtime.
pub fn measure(presets: &[String], runtimes: &[ActKernels], reps: usize) -> Result<Vec<LatencyRow>> {
    tch::set_num_threads(1);
    let mut rows = Vec::new();
    for name in presets {
        let preset = Preset::load(name)?;
        tch::manual_seed(0);
        let mut policy = ActPolicy::new(&preset.model, Normalization::identity(), Device::Cpu)?;
        let (frame, bytes) = {
            let subject = Subject::new(&policy).with_context(|| format!("preset {name}"))?;
            let (chunk, features) = subject.query()?;
            (subject.frame, chunk_frame_bytes(&features, &chunk)?)
        };
        for &runtime in runtimes {
            policy.set_kernels(runtime);
            let subject = Subject { policy: &policy, qpos: QPOS, frame: frame.clone() };
            let timed = subject.median_ms(reps);
            let (forward_ms, unavailable) = match timed {
                Ok(ms) => (Some(ms), None),
                Err(e) if runtime == ActKernels::Openvino => (None, Some(format!("{e:#}"))),
                Err(e) => return Err(e.context(format!("preset {name} on {runtime}"))),
            };
            for link in LINKS {
                let link_ms = bytes as f64 / link.bytes_per_s * 1e3;
                rows.push(LatencyRow {
                    preset: name.clone(),
                    runtime: runtime.to_string(),
                    forward_ms,
                    unavailable: unavailable.clone(),
                    link: link.name.to_string(),
                    chunk_frame_bytes: bytes,
                    link_ms,
                    latency_steps: forward_ms.map(|f| steps_of(f + link_ms)),
                });
            }
        }
    }
    Ok(rows)
}

/// A 16-bit encoding of a chunk's targets on the link, against f32.
#[derive(Debug, Clone, Serialize)]
pub struct Encoding16 {
    /// ACT preset.
    pub preset: String,
    /// `f16`, or `q16` (int16 with one f32 scale per joint, sent beside it).
    pub encoding: &'static str,
    /// The chunk frame's bytes with f32 targets.
    pub f32_frame_bytes: usize,
    /// The same frame with 16-bit targets (and q16's 14 scales).
    pub frame_bytes: usize,
    /// Targets of the chunk that do not come back bit for bit.
    pub changed: usize,
    /// Targets in the chunk.
    pub targets: usize,
    /// The largest change, in joint units.
    pub max_error: f64,
}

/// What f16 and q16 targets would save on the link for each preset's
/// chunk, and whether they keep the targets exact (they are kept only if
/// every target comes back bit for bit: the policy's own rounding is f32).
///
/// # Errors
/// An unknown preset, or a failed query.
pub fn encodings16(presets: &[String]) -> Result<Vec<Encoding16>> {
    let mut out = Vec::new();
    for name in presets {
        let preset = Preset::load(name)?;
        tch::manual_seed(0);
        let policy = ActPolicy::new(&preset.model, Normalization::identity(), Device::Cpu)?;
        let (chunk, features) = Subject::new(&policy)?.query()?;
        let f32_frame_bytes = chunk_frame_bytes(&features, &chunk)?;
        let flat: Vec<f32> = chunk.iter().flatten().copied().collect();
        // f16: libtorch's round-to-nearest-even conversion and back.
        let half = Vec::<f32>::try_from(Tensor::from_slice(&flat).to_kind(Kind::Half).to_kind(Kind::Float))?;
        // q16: per joint, q = round(x / s) with s = max |x| / 32767.
        let mut scales = [0f32; 14];
        for row in &chunk {
            for (s, x) in scales.iter_mut().zip(row) {
                *s = s.max(x.abs() / 32767.0);
            }
        }
        let q16: Vec<f32> = chunk
            .iter()
            .flat_map(|row| row.iter().zip(&scales).map(|(x, s)| if *s > 0.0 { (x / s).round() * s } else { *x }))
            .collect();
        for (encoding, back, extra) in [("f16", half, 0), ("q16", q16, 14 * 4)] {
            let changed = flat.iter().zip(&back).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
            let max_error = flat.iter().zip(&back).map(|(a, b)| f64::from((a - b).abs())).fold(0.0, f64::max);
            // The same frame with half as many target bytes, plus the scales.
            let actions = vec![0x55u8; flat.len() * 2 + extra];
            out.push(Encoding16 {
                preset: name.clone(),
                encoding,
                f32_frame_bytes,
                frame_bytes: frame_bytes_with(&features, &actions)?,
                changed,
                targets: flat.len(),
                max_error,
            });
        }
    }
    Ok(out)
}

/// The bytes of a `Chunk` frame whose actions travel as `actions`.
fn frame_bytes_with(features: &[f32], actions: &[u8]) -> Result<usize> {
    use selector_core::link::{encode_frame, HostMessage};
    let features: Vec<u8> = features.iter().flat_map(|v| v.to_le_bytes()).collect();
    let message = HostMessage::Chunk { seq: 1, first_of_episode: false, features: &features, actions };
    let room = 2 * (features.len() + actions.len()) + 64;
    let (mut scratch, mut out) = (vec![0u8; room], vec![0u8; room]);
    let frame = encode_frame(&message, &mut scratch, &mut out).map_err(|e| anyhow::anyhow!("chunk frame: {e}"))?;
    Ok(frame.len())
}

/// The 16-bit encodings as a Markdown table, with the link time on the
/// shipped UART (921,600 baud).
pub fn markdown16(rows: &[Encoding16]) -> String {
    let uart = LINKS[1];
    let ms = |bytes: usize| bytes as f64 / uart.bytes_per_s * 1e3;
    let mut out = String::from(
        "| preset | encoding | chunk frame bytes (f32) | UART 921600 ms (f32) | targets changed | largest change | kept |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {} ({}) | {:.1} ({:.1}) | {} of {} | {:.2e} | {} |\n",
            r.preset,
            r.encoding,
            r.frame_bytes,
            r.f32_frame_bytes,
            ms(r.frame_bytes),
            ms(r.f32_frame_bytes),
            r.changed,
            r.targets,
            r.max_error,
            if r.changed == 0 { "yes" } else { "no: not exact to f32" }
        ));
    }
    out
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[LatencyRow]) -> String {
    let mut out = String::from(
        "| preset | runtime | forward ms (1 thread) | link | chunk frame bytes | link ms | d (steps of 20 ms) |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let forward = r.forward_ms.map_or("unavailable".into(), |f| format!("{f:.1}"));
        let d = r.latency_steps.map_or("-".into(), |d| d.to_string());
        out.push_str(&format!(
            "| {} | {} | {forward} | {} | {} | {:.1} | {d} |\n",
            r.preset, r.runtime, r.link, r.chunk_frame_bytes, r.link_ms
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_partial_step_counts_whole() {
        assert_eq!((steps_of(0.0), steps_of(0.1), steps_of(20.0), steps_of(20.1)), (0, 1, 1, 2));
    }

    #[test]
    fn a_chunk_frame_carries_the_targets_and_features_with_little_overhead() {
        let chunk = vec![[0.25f32; 14]; 100];
        let features = vec![0.5f32; 768];
        let bytes = chunk_frame_bytes(&features, &chunk).unwrap();
        let payload = 4 * (100 * 14 + 768);
        // postcard lengths, tag, seq, flag, CRC, COBS and the delimiter: a few dozen bytes.
        assert!(bytes > payload && bytes < payload + payload / 200 + 32, "{bytes} for {payload}");
    }
}
