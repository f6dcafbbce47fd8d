//! Host-side image writer and q8 calibration (feature `std`).
//!
//! Parameters come in the trainer's natural form (row-major `[out][in]`
//! matrices, as torch's `Linear.weight`); the writer re-lays them out as
//! `image::layout` documents and seals the image with its CRC.

use std::path::Path;
use std::vec;
use std::vec::Vec;

use crate::error::{Error, Section};
use crate::image::layout::{blocked_index, q8_index, q8_stored_byte, q8_weight_len, Layout, Span};
use crate::image::{write_header, Header, HeaderBody, Kind, Provenance, CRC, CRC_LEN, MAX_HEADER_LEN};
use crate::profile::Profile;
use crate::{quant, MAX_CANDIDATES, NUM_LAYERS};

/// One linear layer, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseParams {
    /// Output rows.
    pub out_dim: usize,
    /// Inputs per row.
    pub in_dim: usize,
    /// `out_dim * in_dim` weights, row `r` at `[r * in_dim ..]`.
    pub weight: Vec<f32>,
    /// `out_dim` biases.
    pub bias: Vec<f32>,
}

impl DenseParams {
    /// `W x + b` in f32, summed in index order.
    pub fn apply(&self, x: &[f32], relu: bool) -> Vec<f32> {
        (0..self.out_dim)
            .map(|r| {
                let row = &self.weight[r * self.in_dim..(r + 1) * self.in_dim];
                let mut acc = 0.0f32;
                for (&w, &v) in row.iter().zip(x) {
                    acc = acc + w * v;
                }
                let v = acc + self.bias[r];
                if relu && v <= 0.0 {
                    0.0
                } else {
                    v
                }
            })
            .collect()
    }
}

/// Per-feature normalisation `(x - mean) / std`.
#[derive(Debug, Clone, PartialEq)]
pub struct NormalizationParams {
    /// D means.
    pub mean: Vec<f32>,
    /// D standard deviations, > 0.
    pub std: Vec<f32>,
}

/// Everything a selector image holds, in trainer form.
#[derive(Debug, Clone, PartialEq)]
pub struct SelectorParams {
    /// K.
    pub chunk_len: u16,
    /// Candidate chunk lengths.
    pub candidates: Vec<u16>,
    /// Optional input normalisation.
    pub normalization: Option<NormalizationParams>,
    /// Hidden layers 0..=2 (D->H, H->H, H->H) and the head (H->C).
    pub layers: [DenseParams; NUM_LAYERS],
    /// The execution mode and input the selector was trained for.
    pub profile: Profile,
    /// The task and ACT it was trained for (`None`: an image in the format
    /// before version 4).
    pub provenance: Option<Provenance>,
}

impl SelectorParams {
    /// D.
    pub fn input_dim(&self) -> usize {
        self.layers[0].in_dim
    }

    /// H.
    pub fn hidden_dim(&self) -> usize {
        self.layers[0].out_dim
    }

    /// The normalised input, as the first layer sees it.
    pub fn normalize(&self, features: &[f32]) -> Vec<f32> {
        match &self.normalization {
            Some(n) => features.iter().zip(&n.mean).zip(&n.std).map(|((&x, &m), &s)| (x - m) / s).collect(),
            None => features.to_vec(),
        }
    }

    /// f32 logits, computed plainly (row-major, no blocking).
    pub fn logits(&self, features: &[f32]) -> Vec<f32> {
        self.activations(features).pop().unwrap_or_default()
    }

    /// The input of each layer and, last, the logits.
    fn activations(&self, features: &[f32]) -> Vec<Vec<f32>> {
        let mut acts = vec![self.normalize(features)];
        for (l, layer) in self.layers.iter().enumerate() {
            let next = layer.apply(acts.last().map(Vec::as_slice).unwrap_or(&[]), l + 1 < NUM_LAYERS);
            acts.push(next);
        }
        acts
    }

    /// Checks shapes and builds the header for `kind`.
    fn header(&self, kind: Kind, activation_scales: [f32; NUM_LAYERS]) -> Result<Header, Error> {
        let (d, h, c) = (self.input_dim(), self.hidden_dim(), self.candidates.len());
        let shapes = [(h, d), (h, h), (h, h), (c, h)];
        for (l, (layer, &(out_dim, in_dim))) in self.layers.iter().zip(&shapes).enumerate() {
            let n = l as u8;
            expect_len(Section::Weight(n), out_dim * in_dim, layer.weight.len())?;
            expect_len(Section::Weight(n), out_dim, layer.out_dim)?;
            expect_len(Section::Weight(n), in_dim, layer.in_dim)?;
            expect_len(Section::Bias(n), out_dim, layer.bias.len())?;
        }
        if let Some(norm) = &self.normalization {
            expect_len(Section::NormMean, d, norm.mean.len())?;
            expect_len(Section::NormStd, d, norm.std.len())?;
        }
        if c > MAX_CANDIDATES {
            return Err(Error::DimensionOutOfRange {
                dim: crate::error::Dim::Candidates,
                value: u32::try_from(c).unwrap_or(u32::MAX),
                max: MAX_CANDIDATES as u32,
            });
        }
        let field = |v: usize| u32::try_from(v).map_err(|_| Error::SizeOverflow);
        let body = HeaderBody {
            kind: kind.to_byte(),
            input_dim: field(d)?,
            hidden_dim: field(h)?,
            num_candidates: field(c)?,
            chunk_len: self.chunk_len,
            candidates: self.candidates.iter().copied().collect(),
            normalization: self.normalization.is_some(),
            activation_scales,
            execution: self.profile.execution.to_byte(),
            features: self.profile.features.to_byte(),
            provenance: self.provenance.clone(),
        };
        Header::validate(&body, usize::MAX, usize::MAX)
    }
}

fn expect_len(section: Section, expected: usize, found: usize) -> Result<(), Error> {
    if expected == found {
        Ok(())
    } else {
        Err(Error::ShapeMismatch { section, expected, found })
    }
}

/// An image in a 4-byte-aligned buffer, ready to be decoded in place.
#[derive(Clone, PartialEq, Eq)]
pub struct AlignedImage {
    words: Vec<u32>,
    len: usize,
}

impl std::fmt::Debug for AlignedImage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "AlignedImage({} bytes)", self.len)
    }
}

impl AlignedImage {
    /// Copies bytes into an aligned buffer.
    pub fn from_bytes(bytes: &[u8]) -> Self {
        let mut words = vec![0u32; bytes.len().div_ceil(4)];
        bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
        AlignedImage { words, len: bytes.len() }
    }

    /// Reads an image file (not yet validated).
    pub fn read(path: &Path) -> std::io::Result<Self> {
        Ok(Self::from_bytes(&std::fs::read(path)?))
    }

    /// The image bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &bytemuck::cast_slice::<u32, u8>(&self.words)[..self.len]
    }

    /// Mutable image bytes (for tests that corrupt images).
    pub fn as_bytes_mut(&mut self) -> &mut [u8] {
        &mut bytemuck::cast_slice_mut::<u32, u8>(&mut self.words)[..self.len]
    }

    /// Writes the image to a file, through a temporary name so a killed write
    /// never leaves a half image under the final name.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let tmp = path.with_extension("ksel.tmp");
        std::fs::write(&tmp, self.as_bytes())?;
        std::fs::rename(&tmp, path)
    }
}

/// Serialises the header, lays out the payload with `fill`, and appends the CRC.
///
/// # Errors
/// [`Error::SizeOverflow`] when a header field does not fit, the header does
/// not fit [`MAX_HEADER_LEN`], or the image would not fit this target's memory.
fn seal(header: &Header, fill: impl FnOnce(&Layout, &mut [u8])) -> Result<AlignedImage, Error> {
    let mut head = [0u8; MAX_HEADER_LEN];
    let header_len = write_header(&header.to_body()?, &mut head)?;
    let layout = Layout::new(header, header_len)?;
    let mut bytes = vec![0u8; layout.image_len()];
    bytes[..header_len].copy_from_slice(&head[..header_len]);
    fill(&layout, &mut bytes);
    let crc = CRC.checksum(&bytes[..layout.payload_end]);
    bytes[layout.payload_end..layout.payload_end + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
    Ok(AlignedImage::from_bytes(&bytes))
}

fn put<T: bytemuck::Pod>(bytes: &mut [u8], span: Span, values: &[T]) {
    bytes[span.start..span.end()].copy_from_slice(bytemuck::cast_slice(values));
}

fn put_norm(bytes: &mut [u8], layout: &Layout, params: &SelectorParams) {
    if let Some(norm) = &params.normalization {
        put(bytes, layout.norm_mean, &norm.mean);
        put(bytes, layout.norm_std, &norm.std);
    }
}

/// `image` (any version) under a new header that records `provenance`: the
/// same network, profile and payload bytes, a new header and CRC. With a
/// provenance the image is version 4 (for images written before the format
/// recorded what they were trained for); without one it is the version the
/// encoder writes for that network, so the older image's bytes come back.
/// Any provenance `image` records is replaced.
///
/// # Errors
/// What [`crate::image::decode`] finds wrong with `image` (with the format's
/// largest dimensions as limits), or [`Error::SizeOverflow`] when the new
/// header does not fit [`MAX_HEADER_LEN`].
pub fn with_provenance(image: &[u8], provenance: Option<Provenance>) -> Result<AlignedImage, Error> {
    let aligned = AlignedImage::from_bytes(image);
    let max = crate::image::FORMAT_MAX_DIM as usize;
    let old = crate::image::decode(aligned.as_bytes(), max, max)?;
    let payload = &old.bytes[old.layout.payload_start..old.layout.payload_end];
    let header = Header { provenance, ..old.header.clone() };
    let mut copied = Ok(());
    let sealed = seal(&header, |layout, bytes| {
        // Every array lies at the same offset from the payload's start, which
        // both headers align to ALIGN, so the payload moves as one block.
        let target = &mut bytes[layout.payload_start..layout.payload_end];
        if target.len() == payload.len() {
            target.copy_from_slice(payload);
        } else {
            copied = Err(Error::LengthMismatch { expected: payload.len(), found: target.len() });
        }
    })?;
    copied.map(|()| sealed)
}

/// Writes an f32 image.
pub fn encode_f32(params: &SelectorParams) -> Result<AlignedImage, Error> {
    let header = params.header(Kind::F32, [0.0; NUM_LAYERS])?;
    seal(&header, |layout, bytes| {
        put_norm(bytes, layout, params);
        for (layer, spans) in params.layers.iter().zip(&layout.layers) {
            let (out_dim, in_dim) = (layer.out_dim, layer.in_dim);
            let mut blocked = vec![0.0f32; out_dim * in_dim];
            for r in 0..out_dim {
                for j in 0..in_dim {
                    blocked[blocked_index(r, j, out_dim, in_dim)] = layer.weight[r * in_dim + j];
                }
            }
            put(bytes, spans.weight, &blocked);
            put(bytes, spans.bias, &layer.bias);
        }
    })
}

/// Per-layer int16 activation scales, measured on real features.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Scale of each linear layer's int16 input (real = q * scale).
    pub activation_scales: [f32; NUM_LAYERS],
}

/// Headroom over the calibration maximum: features beyond the calibration set
/// (the tails of real rollouts) saturate only past twice its range. Costs one
/// of int16's 15 bits.
pub const CALIBRATION_HEADROOM: f32 = 2.0;

/// Measures each layer's input range over `features` (f32 forward passes) and
/// maps [`CALIBRATION_HEADROOM`] times its maximum magnitude to 32767.
pub fn calibrate<'f>(
    params: &SelectorParams,
    features: impl IntoIterator<Item = &'f [f32]>,
) -> Result<Calibration, Error> {
    let mut max_abs = [0.0f32; NUM_LAYERS];
    let mut seen = 0usize;
    for x in features {
        expect_len(Section::NormMean, params.input_dim(), x.len())?;
        if let Some(index) = x.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFiniteInput { index });
        }
        let acts = params.activations(x);
        for (m, act) in max_abs.iter_mut().zip(&acts) {
            *m = act.iter().fold(*m, |acc, v| acc.max(v.abs()));
        }
        seen += 1;
    }
    if seen == 0 {
        return Err(Error::EmptyCalibration);
    }
    let full_scale = quant::ACTIVATION_MAX as f32;
    let activation_scales =
        max_abs.map(|m| if m > 0.0 && m.is_finite() { m * CALIBRATION_HEADROOM / full_scale } else { 1.0 });
    Ok(Calibration { activation_scales })
}

/// Symmetric per-row int8 quantisation of one layer, in the stored row-quad
/// layout (see `image::layout`): (weights, row scales).
fn quantize_rows(layer: &DenseParams) -> (Vec<i8>, Vec<f32>) {
    let mut stored = vec![0u8; q8_weight_len(layer.out_dim, layer.in_dim)];
    // Padding (columns past `in`, rows past `out`) holds zero weights.
    for (i, byte) in stored.iter_mut().enumerate() {
        *byte = q8_stored_byte(i % 2, 0);
    }
    let mut scales = Vec::with_capacity(layer.out_dim);
    for (r, row) in layer.weight.chunks_exact(layer.in_dim).enumerate() {
        let max = row.iter().fold(0.0f32, |m, w| m.max(w.abs()));
        let scale = if max > 0.0 { max / 127.0 } else { 1.0 };
        for (col, &w) in row.iter().enumerate() {
            let q = (w / scale).round().clamp(-127.0, 127.0) as i8;
            stored[q8_index(r, col, layer.in_dim)] = q8_stored_byte(r, q);
        }
        scales.push(scale);
    }
    (stored.into_iter().map(|b| b as i8).collect(), scales)
}

/// Bias in accumulator units; an error if one does not fit i32.
fn quantize_bias(bias: &[f32], input_scale: f32, weight_scales: &[f32], layer: u8) -> Result<Vec<i32>, Error> {
    bias.iter()
        .zip(weight_scales)
        .enumerate()
        .map(|(r, (&b, &s))| {
            let q = (b as f64 / (input_scale as f64 * s as f64)).round();
            if q.abs() <= i32::MAX as f64 {
                Ok(q as i32)
            } else {
                Err(Error::InvalidRequantization { section: Section::Bias(layer), index: r })
            }
        })
        .collect()
}

/// Writes a q8 image with the given calibration.
pub fn encode_q8(params: &SelectorParams, calibration: &Calibration) -> Result<AlignedImage, Error> {
    let quantized: Vec<(Vec<i8>, Vec<f32>)> = params.layers.iter().map(quantize_rows).collect();
    // A requantisation multiplier must stay below 2^7: where a layer's outputs
    // were nearly dead in calibration, coarsen the next scale to fit.
    let mut scales = calibration.activation_scales;
    for l in 0..NUM_LAYERS - 1 {
        let max_ws = quantized[l].1.iter().fold(0.0f32, |m, &s| m.max(s));
        let floor = (scales[l] as f64 * max_ws as f64 / 64.0) as f32;
        if scales[l + 1] < floor {
            scales[l + 1] = floor;
        }
    }
    let header = params.header(Kind::Q8, scales)?;
    let mut layers = Vec::with_capacity(NUM_LAYERS);
    for (l, (layer, (weight, weight_scale))) in params.layers.iter().zip(quantized).enumerate() {
        let bias = quantize_bias(&layer.bias, scales[l], &weight_scale, l as u8)?;
        let mut multiplier = Vec::new();
        let mut shift = Vec::new();
        let mut output_scale = Vec::new();
        if l + 1 < NUM_LAYERS {
            for (r, &s) in weight_scale.iter().enumerate() {
                let real = scales[l] as f64 * s as f64 / scales[l + 1] as f64;
                let (m, sh) = quant::quantize_multiplier(real)
                    .ok_or(Error::InvalidRequantization { section: Section::Multiplier(l as u8), index: r })?;
                multiplier.push(m);
                shift.push(sh);
            }
        } else {
            output_scale = weight_scale.iter().map(|&s| scales[l] * s).collect();
        }
        layers.push((weight, bias, multiplier, shift, output_scale, weight_scale));
    }
    seal(&header, |layout, bytes| {
        put_norm(bytes, layout, params);
        for ((weight, bias, multiplier, shift, output_scale, weight_scale), spans) in layers.iter().zip(&layout.layers)
        {
            put(bytes, spans.weight, weight);
            put(bytes, spans.bias, bias);
            put(bytes, spans.multiplier, multiplier);
            put(bytes, spans.shift, shift);
            put(bytes, spans.output_scale, output_scale);
            put(bytes, spans.weight_scale, weight_scale);
        }
    })
}
