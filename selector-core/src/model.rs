//! A decoded selector and its forward pass.

use crate::chunk::{self, Row, Rows};
use crate::decision::{self, Decision, Logits};
use crate::error::Error;
use crate::image::layout::q8_row_len;
use crate::image::{self, DecodedImage, Header, Kind};
use crate::mlp::{DenseF32, DenseQ8, HeadQ8};
use crate::profile::FeatureSet;
use crate::{quant, NUM_HIDDEN_LAYERS, NUM_LAYERS};

/// Activation buffers for a model with at most `MAX_INPUT` features and
/// `MAX_HIDDEN` hidden units. Kept apart from [`Model`] so firmware can place
/// them in a static and reuse them across decisions.
pub struct Scratch<const MAX_INPUT: usize, const MAX_HIDDEN: usize> {
    input: [f32; MAX_INPUT],
    hidden: [[f32; MAX_HIDDEN]; 2],
    q_input: Words<[i16; MAX_INPUT]>,
    q_hidden: [Words<[i16; MAX_HIDDEN]>; 2],
}

/// Word alignment, so the DSP kernel can load int16 activations two words at a time (LDRD).
#[repr(align(4))]
struct Words<T>(T);

impl<const MAX_INPUT: usize, const MAX_HIDDEN: usize> Scratch<MAX_INPUT, MAX_HIDDEN> {
    /// Zeroed buffers; `const` so they can live in a `static`.
    pub const fn new() -> Self {
        Scratch {
            input: [0.0; MAX_INPUT],
            hidden: [[0.0; MAX_HIDDEN]; 2],
            q_input: Words([0; MAX_INPUT]),
            q_hidden: [Words([0; MAX_HIDDEN]), Words([0; MAX_HIDDEN])],
        }
    }
}

impl<const MAX_INPUT: usize, const MAX_HIDDEN: usize> Default for Scratch<MAX_INPUT, MAX_HIDDEN> {
    fn default() -> Self {
        Self::new()
    }
}

/// Per-feature `(x - mean) / std`, borrowed from the image.
#[derive(Debug, Clone, Copy)]
pub struct Normalization<'a> {
    /// D means.
    pub mean: &'a [f32],
    /// D standard deviations, all > 0.
    pub std: &'a [f32],
}

/// The weights, by kind.
#[derive(Debug, Clone, Copy)]
pub enum Weights<'a> {
    /// Three hidden layers and the head, in f32.
    F32 {
        /// Linear layers 0..=3.
        layers: [DenseF32<'a>; NUM_LAYERS],
    },
    /// Three q8 hidden layers and the q8 head.
    Q8 {
        /// Hidden layers 0..=2.
        hidden: [DenseQ8<'a>; NUM_HIDDEN_LAYERS],
        /// The head.
        head: HeadQ8<'a>,
        /// Scale of the first layer's int16 input.
        input_scale: f32,
    },
}

/// A validated selector whose dimensions fit `Scratch<MAX_INPUT, MAX_HIDDEN>`.
/// Weights stay in the borrowed image; nothing is copied.
#[derive(Debug, Clone)]
pub struct Model<'a, const MAX_INPUT: usize, const MAX_HIDDEN: usize> {
    header: Header,
    normalization: Option<Normalization<'a>>,
    weights: Weights<'a>,
}

impl<'a, const MAX_INPUT: usize, const MAX_HIDDEN: usize> Model<'a, MAX_INPUT, MAX_HIDDEN> {
    /// Decodes and validates a `.ksel` image (see [`image::decode`]).
    pub fn decode(bytes: &'a [u8]) -> Result<Self, Error> {
        let image = image::decode(bytes, MAX_INPUT, MAX_HIDDEN)?;
        Ok(Self::from_image(&image))
    }

    fn from_image(image: &DecodedImage<'a>) -> Self {
        let layout = &image.layout;
        let normalization = image
            .header
            .normalization
            .then(|| Normalization { mean: image.f32s(layout.norm_mean), std: image.f32s(layout.norm_std) });
        let weights = match image.header.kind {
            Kind::F32 => Weights::F32 {
                layers: core::array::from_fn(|l| {
                    let s = &layout.layers[l];
                    DenseF32 {
                        out_dim: s.out_dim,
                        in_dim: s.in_dim,
                        weight: image.f32s(s.weight),
                        bias: image.f32s(s.bias),
                    }
                }),
            },
            Kind::Q8 => {
                let head = &layout.layers[NUM_LAYERS - 1];
                Weights::Q8 {
                    hidden: core::array::from_fn(|l| {
                        let s = &layout.layers[l];
                        DenseQ8 {
                            out_dim: s.out_dim,
                            in_dim: s.in_dim,
                            weight: image.i8s(s.weight),
                            bias: image.i32s(s.bias),
                            multiplier: image.i32s(s.multiplier),
                            shift: image.i32s(s.shift),
                        }
                    }),
                    head: HeadQ8 {
                        out_dim: head.out_dim,
                        in_dim: head.in_dim,
                        weight: image.i8s(head.weight),
                        bias: image.i32s(head.bias),
                        output_scale: image.f32s(head.output_scale),
                    },
                    input_scale: image.header.activation_scales[0],
                }
            }
        };
        Model { header: image.header.clone(), normalization, weights }
    }

    /// The validated header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Writes the selector's input into `out[..D]` and returns it: ACT's
    /// encoder features, then, when the image reads the chunk
    /// ([`FeatureSet::EncoderAndChunk`]), the chunk features of `chunk`.
    ///
    /// # Errors
    /// [`Error::InputLength`] when `encoder` is not [`Header::encoder_dim`]
    /// long or `out` is shorter than D, and the errors of
    /// [`chunk::features::compute`].
    pub fn input_for<'o>(&self, encoder: &[f32], chunk: &[Row], out: &'o mut [f32]) -> Result<&'o [f32], Error> {
        let (d, e) = (self.header.input_dim, self.header.encoder_dim());
        if encoder.len() != e {
            return Err(Error::InputLength { expected: e, found: encoder.len() });
        }
        let available = out.len();
        let out = out.get_mut(..d).ok_or(Error::InputLength { expected: d, found: available })?;
        let (head, tail) = out.split_at_mut(e);
        head.copy_from_slice(encoder);
        self.chunk_inputs(chunk, tail)?;
        Ok(out)
    }

    /// Writes the part of the input that comes from the chunk (the D -
    /// [`Header::encoder_dim`] values after the encoder features) into
    /// `out`, from any [`Rows`]: the firmware fills its input in place, with
    /// the encoder features already there, from the chunk's wire bytes.
    /// [`Model::input_for`] is this after copying the encoder features.
    ///
    /// # Errors
    /// [`Error::InputLength`] when `out` does not hold exactly those values,
    /// and the errors of [`chunk::features::compute`].
    pub fn chunk_inputs<R: Rows + ?Sized>(&self, chunk: &R, out: &mut [f32]) -> Result<(), Error> {
        match self.header.profile.features {
            FeatureSet::EncoderAndChunk => chunk::features::compute_rows(chunk, &self.header.candidates, out),
            FeatureSet::Encoder if out.is_empty() => Ok(()),
            FeatureSet::Encoder => Err(Error::InputLength { expected: 0, found: out.len() }),
        }
    }

    /// The weights, for inspection and tests.
    pub fn weights(&self) -> &Weights<'a> {
        &self.weights
    }

    /// The head's logits for one feature vector.
    pub fn logits(&self, features: &[f32], scratch: &mut Scratch<MAX_INPUT, MAX_HIDDEN>) -> Result<Logits, Error> {
        let (d, h, c) = (self.header.input_dim, self.header.hidden_dim, self.header.num_candidates());
        if features.len() != d {
            return Err(Error::InputLength { expected: d, found: features.len() });
        }
        if let Some(index) = features.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFiniteInput { index });
        }
        let mut logits = Logits::new();
        // C <= MAX_CANDIDATES was checked when the header was decoded.
        let _ = logits.resize(c, 0.0);
        match &self.weights {
            Weights::F32 { layers } => {
                let x = &mut scratch.input[..d];
                match &self.normalization {
                    Some(norm) => {
                        for (((out, &v), &m), &s) in x.iter_mut().zip(features).zip(norm.mean).zip(norm.std) {
                            *out = (v - m) / s;
                        }
                        if !x.iter().all(|v| v.is_finite()) {
                            return Err(Error::NonFiniteActivation { layer: 255 });
                        }
                    }
                    None => x.copy_from_slice(features),
                }
                let [a, b] = &mut scratch.hidden;
                let (a, b) = (&mut a[..h], &mut b[..h]);
                layers[0].forward(x, a, true);
                check_finite(a, 0)?;
                layers[1].forward(a, b, true);
                check_finite(b, 1)?;
                layers[2].forward(b, a, true);
                check_finite(a, 2)?;
                layers[3].forward(a, &mut logits, false);
            }
            Weights::Q8 { hidden, head, input_scale } => {
                // Rows are padded to multiples of 4; padding meets zero weights.
                let (d4, h4) = (q8_row_len(d), q8_row_len(h));
                let q = &mut scratch.q_input.0[..d4];
                // Normalise and quantise in one pass (the same arithmetic as
                // the f32 path's normalisation, then `quantize_input`).
                let (q, padding) = q.split_at_mut(d);
                padding.fill(0);
                match &self.normalization {
                    Some(norm) => {
                        for (((out, &v), &m), &s) in q.iter_mut().zip(features).zip(norm.mean).zip(norm.std) {
                            let z = (v - m) / s;
                            if !z.is_finite() {
                                return Err(Error::NonFiniteActivation { layer: 255 });
                            }
                            *out = quant::quantize_input(z, *input_scale);
                        }
                    }
                    None => {
                        for (out, &v) in q.iter_mut().zip(features) {
                            *out = quant::quantize_input(v, *input_scale);
                        }
                    }
                }
                let q = &scratch.q_input.0[..d4];
                let sum_q = crate::mlp::q8::sum_activations(q);
                let [Words(a), Words(b)] = &mut scratch.q_hidden;
                let (a, b) = (&mut a[..h4], &mut b[..h4]);
                let sum_a = hidden[0].forward(q, sum_q, a);
                let sum_b = hidden[1].forward(a, sum_a, b);
                let sum_a = hidden[2].forward(b, sum_b, a);
                head.forward(a, sum_a, &mut logits);
            }
        }
        check_finite(&logits, 3)?;
        Ok(logits)
    }

    /// Greedy decision: the candidate with the largest logit (ties: smaller index).
    ///
    /// ```
    /// # #[cfg(feature = "std")] {
    /// use selector_core::encode::{encode_f32, DenseParams, SelectorParams};
    /// use selector_core::{Error, Model, Scratch};
    ///
    /// // A selector whose head prefers candidate 2 (k' = 100) by its bias.
    /// let dense = |out_dim: usize, in_dim: usize| DenseParams {
    ///     out_dim,
    ///     in_dim,
    ///     weight: vec![0.1; out_dim * in_dim],
    ///     bias: vec![0.0; out_dim],
    /// };
    /// let mut head = dense(3, 8);
    /// head.bias[2] = 5.0;
    /// let params = SelectorParams {
    ///     chunk_len: 100,
    ///     candidates: vec![1, 50, 100],
    ///     normalization: None,
    ///     layers: [dense(8, 4), dense(8, 8), dense(8, 8), head],
    ///     profile: Default::default(),
    ///     provenance: None,
    /// };
    /// let image = encode_f32(&params).unwrap();
    /// let model = Model::<64, 32>::decode(image.as_bytes()).unwrap();
    /// let mut scratch = Scratch::<64, 32>::new(); // reusable, no allocation
    ///
    /// let decision = model.select(&[0.5, -0.25, 1.0, 0.0], &mut scratch).unwrap();
    /// assert_eq!((decision.index, decision.k), (2, 100));
    /// assert_eq!(decision.logits.len(), 3);
    /// // The same bits as the plain f32 reference, in the same order.
    /// let reference = params.logits(&[0.5, -0.25, 1.0, 0.0]);
    /// assert!(decision.logits.iter().zip(&reference).all(|(a, b)| a.to_bits() == b.to_bits()));
    ///
    /// // Non-finite input is an error, never a decision.
    /// let nan = model.select(&[0.5, f32::NAN, 1.0, 0.0], &mut scratch);
    /// assert_eq!(nan.map(|d| d.k), Err(Error::NonFiniteInput { index: 1 }));
    /// # }
    /// ```
    pub fn select(&self, features: &[f32], scratch: &mut Scratch<MAX_INPUT, MAX_HIDDEN>) -> Result<Decision, Error> {
        let logits = self.logits(features, scratch)?;
        let index = decision::argmax(&logits);
        Ok(self.decision(index, logits))
    }

    /// Sampled decision: inverts softmax(logits)'s CDF at `uniform` in [0, 1).
    pub fn select_sampled(
        &self,
        features: &[f32],
        uniform: f32,
        scratch: &mut Scratch<MAX_INPUT, MAX_HIDDEN>,
    ) -> Result<Decision, Error> {
        if !(uniform.is_finite() && (0.0..1.0).contains(&uniform)) {
            return Err(Error::InvalidUniform);
        }
        let logits = self.logits(features, scratch)?;
        let index = decision::sample(&logits, uniform)?;
        Ok(self.decision(index, logits))
    }

    fn decision(&self, index: usize, logits: Logits) -> Decision {
        Decision { index, k: self.header.candidates[index], logits }
    }
}

fn check_finite(values: &[f32], layer: u8) -> Result<(), Error> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::NonFiniteActivation { layer })
    }
}
