//! The ACT network (Zhao et al. 2023): a CVAE whose decoder is a DETR-style
//! transformer. Shapes use B = batch, K = chunk size, d = d_model, L = latent
//! dimension (32), N = image tokens (h * w of the backbone's feature map),
//! H = attention heads. All tensors are batch-first.
//!
//! Token layout of the main encoder: position 0 is the **style token** (a
//! linear projection of z), position 1 the **joint-state token** (a linear
//! projection of the normalised qpos), positions 2 .. 2 + N the **image
//! tokens** (backbone feature map, 1x1 convolution to d, row-major over the
//! feature map). Sine (images) and learned (style, joint state) position
//! embeddings are added to queries and keys of every attention layer, as in
//! DETR/ACT; the transformer layers are post-norm.
//!
//! All K decoder queries pass through **every** configured decoder layer and
//! the final layer norm; the action head reads the last layer's output (the
//! original ACT code used only the first layer's output).

use anyhow::{ensure, Result};
use tch::nn;
use tch::{Kind, Tensor};

use super::config::{ActConfig, ACTION_DIM, STATE_DIM};
use super::kernels::{ActKernels, Pass};

/// Index of the style token in the encoder's token sequence.
pub const STYLE_TOKEN: i64 = 0;
/// Index of the joint-state token in the encoder's token sequence.
pub const STATE_TOKEN: i64 = 1;
/// Index of the first image token in the encoder's token sequence.
pub const FIRST_IMAGE_TOKEN: i64 = 2;

use super::backbone::{Backbone, Conv2d};
use super::transformer::{DecoderLayer, EncoderLayer};

/// DETR's normalised 2-D sine position embedding of an h x w feature map:
/// [h * w, d], row-major; the first d/2 channels encode the row, the last
/// d/2 the column, alternating sin and cos per frequency.
pub fn sine_position_embedding_2d(h: i64, w: i64, d: i64) -> Tensor {
    let half = d / 2;
    let scale = 2.0 * std::f64::consts::PI;
    let temperature: f64 = 10000.0;
    let mut data = vec![0f32; (h * w * d) as usize];
    for y in 0..h {
        for x in 0..w {
            // Positions 1..=n normalised to (0, 2 pi].
            let ys = (y + 1) as f64 / (h as f64 + 1e-6) * scale;
            let xs = (x + 1) as f64 / (w as f64 + 1e-6) * scale;
            let row = ((y * w + x) * d) as usize;
            for i in 0..half {
                let freq = temperature.powf((2 * (i / 2)) as f64 / half as f64);
                let (vy, vx) = (ys / freq, xs / freq);
                let (ey, ex) = if i % 2 == 0 { (vy.sin(), vx.sin()) } else { (vy.cos(), vx.cos()) };
                data[row + i as usize] = ey as f32;
                data[row + (half + i) as usize] = ex as f32;
            }
        }
    }
    Tensor::from_slice(&data).view([h * w, d])
}

/// The fixed 1-D sinusoid table of the original transformer: [n, d].
pub fn sine_position_table_1d(n: i64, d: i64) -> Tensor {
    let mut data = vec![0f32; (n * d) as usize];
    for pos in 0..n {
        for i in 0..d {
            let angle = pos as f64 / 10000f64.powf((2 * (i / 2)) as f64 / d as f64);
            data[(pos * d + i) as usize] = if i % 2 == 0 { angle.sin() } else { angle.cos() } as f32;
        }
    }
    Tensor::from_slice(&data).view([n, d])
}

/// The CVAE encoder (training only): [CLS, qpos, K actions] -> (mu, logvar).
#[derive(Debug)]
struct LatentEncoder {
    cls: Tensor,
    state_proj: nn::Linear,
    action_proj: nn::Linear,
    layers: Vec<EncoderLayer>,
    out: nn::Linear,
    pos: Tensor,
    latent_dim: i64,
}

/// What [`ActModel::forward_train`] returns.
#[derive(Debug)]
pub struct TrainForward {
    /// Predicted normalised actions [B, K, 14].
    pub actions: Tensor,
    /// Posterior mean of z [B, L].
    pub mu: Tensor,
    /// Posterior log-variance of z [B, L].
    pub logvar: Tensor,
}

/// What [`ActModel::forward_inference`] returns.
#[derive(Debug)]
pub struct InferenceForward {
    /// Predicted normalised actions [B, K, 14].
    pub actions: Tensor,
    /// Encoder output [B, 2 + N, d]: style token, joint-state token, N image tokens.
    pub memory: Tensor,
}

/// The loss terms of a batch (scalar tensors).
#[derive(Debug)]
pub struct LossTerms {
    /// `l1 + kl_weight * kl`.
    pub total: Tensor,
    /// Mean absolute error over the non-padded (step, dimension) entries.
    pub l1: Tensor,
    /// KL(q(z | x) || N(0, I)), summed over z's dimensions, mean over the batch.
    pub kl: Tensor,
}

/// The ACT network. Variables live under the [`nn::Path`] it was built on;
/// the backbone's under `backbone.` (its learning rate is separate).
#[derive(Debug)]
pub struct ActModel {
    config: ActConfig,
    backbone: Backbone,
    input_proj: Conv2d,
    latent_proj: nn::Linear,
    state_proj: nn::Linear,
    /// Learned position embeddings of the style and joint-state tokens [2, d].
    token_pos: Tensor,
    /// Sine position embeddings of the image tokens [N, d] (fixed).
    image_pos: Tensor,
    encoder: Vec<EncoderLayer>,
    /// Learned decoder queries [K, d] (their position embeddings).
    queries: Tensor,
    decoder: Vec<DecoderLayer>,
    decoder_norm: nn::LayerNorm,
    action_head: nn::Linear,
    latent_encoder: LatentEncoder,
}

/// The name prefix of the backbone's variables.
pub const BACKBONE_PREFIX: &str = "backbone.";

impl ActModel {
    /// Builds a freshly initialised model under `p` (seed with
    /// [`tch::manual_seed`] for a reproducible initialisation).
    ///
    /// # Errors
    /// Fails when `config` is invalid.
    pub fn new(p: &nn::Path, config: &ActConfig) -> Result<Self> {
        config.validate()?;
        let c = config;
        let d = c.d_model;
        let (fh, fw) = c.feature_map_size();
        let vp = p / "vae";
        let latent_encoder = LatentEncoder {
            cls: vp.randn("cls", &[1, d], 0.0, 0.02),
            state_proj: nn::linear(&vp / "state_proj", STATE_DIM, d, Default::default()),
            action_proj: nn::linear(&vp / "action_proj", ACTION_DIM, d, Default::default()),
            layers: (0..c.n_vae_encoder_layers).map(|i| EncoderLayer::new(&vp / format!("layer{i}"), c)).collect(),
            out: nn::linear(&vp / "latent_out", d, 2 * c.latent_dim, Default::default()),
            pos: sine_position_table_1d(c.chunk_size + 2, d).to_device(p.device()),
            latent_dim: c.latent_dim,
        };
        Ok(Self {
            config: c.clone(),
            backbone: Backbone::new(p / "backbone", c),
            input_proj: Conv2d::new(p / "input_proj", c.backbone_channels(), d, 1, 1, 0, true),
            latent_proj: nn::linear(p / "latent_proj", c.latent_dim, d, Default::default()),
            state_proj: nn::linear(p / "state_proj", STATE_DIM, d, Default::default()),
            token_pos: p.randn("token_pos", &[2, d], 0.0, 0.02),
            image_pos: sine_position_embedding_2d(fh, fw, d).to_device(p.device()),
            encoder: (0..c.n_encoder_layers)
                .map(|i| EncoderLayer::new(p / "encoder" / format!("layer{i}"), c))
                .collect(),
            queries: p.randn("queries", &[c.chunk_size, d], 0.0, 1.0),
            decoder: (0..c.n_decoder_layers)
                .map(|i| DecoderLayer::new(p / "decoder" / format!("layer{i}"), c))
                .collect(),
            decoder_norm: nn::layer_norm(p / "decoder" / "norm", vec![d], Default::default()),
            action_head: nn::linear(p / "action_head", d, ACTION_DIM, Default::default()),
            latent_encoder,
        })
    }

    /// The architecture.
    pub fn config(&self) -> &ActConfig {
        &self.config
    }

    /// Checks that qpos is [B, 14] and images are [B, H, W, 3] uint8 at the
    /// configured size; returns B.
    fn check_inputs(&self, qpos: &Tensor, images: &Tensor) -> Result<i64> {
        let qs = qpos.size();
        ensure!(qs.len() == 2 && qs[1] == STATE_DIM, "qpos must be [B, {STATE_DIM}], got {qs:?}");
        let is = images.size();
        let (h, w) = (self.config.image_height, self.config.image_width);
        ensure!(
            is.len() == 4 && is[0] == qs[0] && is[1] == h && is[2] == w && is[3] == 3,
            "images must be [{}, {h}, {w}, 3] (the model's image size), got {is:?}",
            qs[0]
        );
        ensure!(images.kind() == Kind::Uint8, "images must be uint8, got {:?}", images.kind());
        Ok(qs[0])
    }

    /// Encoder memory [B, 2 + N, d] from normalised qpos [B, 14], images
    /// [B, H, W, 3] uint8 and z [B, L].
    fn encode(&self, qpos: &Tensor, images: &Tensor, z: &Tensor, pass: Pass) -> Tensor {
        let image_tokens = self.image_tokens(images, pass);
        self.encode_tokens(qpos, &image_tokens, z, pass)
    }

    /// The backbone's image tokens [B, N, d] from images [B, H, W, 3] uint8.
    fn image_tokens(&self, images: &Tensor, pass: Pass) -> Tensor {
        let device = self.queries.device();
        let mean =
            Tensor::from_slice(&self.config.image_mean).to_kind(Kind::Float).to_device(device).view([1, 3, 1, 1]);
        let std = Tensor::from_slice(&self.config.image_std).to_kind(Kind::Float).to_device(device).view([1, 3, 1, 1]);
        let mut x = (images.to_device(device).permute([0, 3, 1, 2]).to_kind(Kind::Float) / 255.0 - mean) / std; // [B, 3, H, W]
        if self.config.coord_channels {
            let (b, h, w) = (x.size()[0], self.config.image_height, self.config.image_width);
            let ys =
                Tensor::linspace(-1.0, 1.0, h, (Kind::Float, device)).view([1, 1, h, 1]).expand([b, 1, h, w], true);
            let xs =
                Tensor::linspace(-1.0, 1.0, w, (Kind::Float, device)).view([1, 1, 1, w]).expand([b, 1, h, w], true);
            x = Tensor::cat(&[x, xs, ys], 1); // [B, 5, H, W]
        }
        // Frozen batch norm normalises with its running statistics even in training.
        let batch_stats = pass.is_train() && !self.config.frozen_batch_norm;
        let features = self.input_proj.forward(&self.backbone.forward(&x, batch_stats, pass), pass); // [B, d, h, w]
        features.flatten(2, 3).transpose(1, 2) // [B, N, d]
    }

    /// Encoder memory [B, 2 + N, d] from normalised qpos [B, 14], image
    /// tokens [B, N, d] and z [B, L].
    fn encode_tokens(&self, qpos: &Tensor, image_tokens: &Tensor, z: &Tensor, pass: Pass) -> Tensor {
        let device = self.queries.device();
        let style = pass.linear(z, &self.latent_proj).unsqueeze(1); // [B, 1, d]
        let state = pass.linear(&qpos.to_device(device).to_kind(Kind::Float), &self.state_proj).unsqueeze(1); // [B, 1, d]
        let mut x = Tensor::cat(&[style, state, image_tokens.shallow_clone()], 1); // [B, 2 + N, d]
        let pos = Tensor::cat(&[&self.token_pos, &self.image_pos], 0); // [2 + N, d]
        for layer in &self.encoder {
            x = layer.forward(&x, &pos, None, pass);
        }
        x
    }

    /// Inference for one observation under S latents (no dropout):
    /// normalised qpos [1, 14], images [1, H, W, 3] uint8, z [S, L] ->
    /// normalised actions [S, K, 14]. The backbone runs once; the encoder
    /// and decoder run for every latent.
    ///
    /// # Errors
    /// Fails on wrong shapes.
    pub fn forward_latents(&self, qpos: &Tensor, images: &Tensor, z: &Tensor, kernels: ActKernels) -> Result<Tensor> {
        let pass = Pass::Eval(kernels);
        let b = self.check_inputs(qpos, images)?;
        ensure!(b == 1, "forward_latents takes one observation, got {b}");
        let l = self.config.latent_dim;
        ensure!(z.dim() == 2 && z.size()[1] == l, "the latents must be [S, {l}], got {:?}", z.size());
        let s = z.size()[0];
        let tokens = self.image_tokens(images, pass); // [1, N, d]
        let n = tokens.size()[1];
        let tokens = tokens.expand([s, n, self.config.d_model], true); // [S, N, d]
        let qpos = qpos.expand([s, STATE_DIM], true); // [S, 14]
        let memory = self.encode_tokens(&qpos, &tokens, &z.to_device(self.queries.device()), pass);
        Ok(self.decode(&memory, pass))
    }

    /// Normalised actions [B, K, 14] from the encoder memory [B, 2 + N, d],
    /// through every decoder layer.
    fn decode(&self, memory: &Tensor, pass: Pass) -> Tensor {
        let b = memory.size()[0];
        let pos = Tensor::cat(&[&self.token_pos, &self.image_pos], 0); // [2 + N, d]
        let mut tgt = Tensor::zeros([b, self.config.chunk_size, self.config.d_model], (Kind::Float, memory.device())); // [B, K, d]
        for layer in &self.decoder {
            tgt = layer.forward(&tgt, &self.queries, memory, &pos, pass);
        }
        pass.linear(&tgt.apply(&self.decoder_norm), &self.action_head) // [B, K, 14]
    }

    /// The CVAE posterior: normalised qpos [B, 14], normalised target actions
    /// [B, K, 14], padding mask [B, K] (true: past the episode end, ignored)
    /// -> (mu [B, L], logvar [B, L]).
    pub fn encode_latent(&self, qpos: &Tensor, actions: &Tensor, is_pad: &Tensor, pass: Pass) -> (Tensor, Tensor) {
        let e = &self.latent_encoder;
        let b = qpos.size()[0];
        let cls = e.cls.unsqueeze(0).expand([b, 1, self.config.d_model], true); // [B, 1, d]
        let state = pass.linear(qpos, &e.state_proj).unsqueeze(1); // [B, 1, d]
        let acts = pass.linear(actions, &e.action_proj); // [B, K, d]
        let mut x = Tensor::cat(&[cls, state, acts], 1); // [B, K + 2, d]
        let keep = Tensor::zeros([b, 2], (Kind::Bool, is_pad.device()));
        let mask = Tensor::cat(&[keep, is_pad.to_kind(Kind::Bool)], 1); // [B, K + 2]
        for layer in &e.layers {
            x = layer.forward(&x, &e.pos, Some(&mask), pass);
        }
        let stats = pass.linear(&x.select(1, 0), &e.out); // [B, 2L]
        (stats.narrow(1, 0, e.latent_dim), stats.narrow(1, e.latent_dim, e.latent_dim))
    }

    /// Training forward: z = mu + exp(logvar / 2) * noise from the CVAE
    /// posterior, with the caller's standard-normal `noise` [B, L] (so the
    /// sample does not depend on torch's global generator). Inputs:
    /// normalised qpos [B, 14], images [B, H, W, 3] uint8, normalised target
    /// actions [B, K, 14], padding mask [B, K] bool. Dropout (in a training `pass`)
    /// draws from torch's global generator.
    ///
    /// # Errors
    /// Fails on wrong shapes.
    pub fn forward_train(
        &self,
        qpos: &Tensor,
        images: &Tensor,
        actions: &Tensor,
        is_pad: &Tensor,
        noise: &Tensor,
        pass: Pass,
    ) -> Result<TrainForward> {
        let b = self.check_inputs(qpos, images)?;
        let k = self.config.chunk_size;
        ensure!(
            actions.size() == [b, k, ACTION_DIM],
            "target actions must be [{b}, {k}, {ACTION_DIM}], got {:?}",
            actions.size()
        );
        ensure!(is_pad.size() == [b, k], "the padding mask must be [{b}, {k}], got {:?}", is_pad.size());
        let l = self.config.latent_dim;
        ensure!(noise.size() == [b, l], "the latent noise must be [{b}, {l}], got {:?}", noise.size());
        let (mu, logvar) = self.encode_latent(qpos, actions, is_pad, pass);
        let z = &mu + (&logvar * 0.5).exp() * noise.to_device(mu.device()); // [B, L]
        let memory = self.encode(qpos, images, &z, pass);
        Ok(TrainForward { actions: self.decode(&memory, pass), mu, logvar })
    }

    /// Inference forward with z = 0 (no dropout) on `kernels`: normalised
    /// qpos [B, 14], images [B, H, W, 3] uint8.
    ///
    /// # Errors
    /// Fails on wrong shapes.
    pub fn forward_inference(&self, qpos: &Tensor, images: &Tensor, kernels: ActKernels) -> Result<InferenceForward> {
        let b = self.check_inputs(qpos, images)?;
        let z = Tensor::zeros([b, self.config.latent_dim], (Kind::Float, self.queries.device()));
        let pass = Pass::Eval(kernels);
        let memory = self.encode(qpos, images, &z, pass);
        Ok(InferenceForward { actions: self.decode(&memory, pass), memory })
    }

    /// The selector features [B, 3d] from an encoder memory [B, 2 + N, d]:
    /// `[mean over memory[:, 2..2+N] (image tokens), memory[:, 1] (joint
    /// state token), memory[:, 0] (style token)]`.
    pub fn selector_features(memory: &Tensor) -> Tensor {
        let n = memory.size()[1] - FIRST_IMAGE_TOKEN;
        let images = memory.narrow(1, FIRST_IMAGE_TOKEN, n).mean_dim(1, false, Kind::Float); // [B, d]
        Tensor::cat(&[images, memory.select(1, STATE_TOKEN), memory.select(1, STYLE_TOKEN)], 1)
        // [B, 3d]
    }

    /// ACT's loss: masked L1 on the normalised actions plus
    /// `kl_weight` times the KL term. `predicted` and `target` are
    /// [B, K, 14], `is_pad` [B, K] (true entries contribute nothing).
    pub fn loss(&self, out: &TrainForward, target: &Tensor, is_pad: &Tensor) -> LossTerms {
        let valid = is_pad.logical_not().to_kind(Kind::Float).unsqueeze(-1); // [B, K, 1]
        let abs = (&out.actions - target).abs() * &valid; // [B, K, 14]
        let count = valid.sum(Kind::Float) * ACTION_DIM as f64;
        let l1 = abs.sum(Kind::Float) / count.clamp_min(1.0);
        let kl = ((&out.logvar + 1.0 - out.mu.square() - out.logvar.exp()) * -0.5)
            .sum_dim_intlist(1, false, Kind::Float)
            .mean(Kind::Float);
        let total = &l1 + &kl * self.config.kl_weight;
        LossTerms { total, l1, kl }
    }
}
