//! ACT configuration: the architecture ([`ActConfig`]), the optimisation
//! settings ([`TrainConfig`]) and the TOML presets that hold both
//! ([`Preset`], files under `host-harness/presets/act/`).

use anyhow::{ensure, Context, Result};
use serde::{Deserialize, Serialize};

/// Joint-state (qpos) dimension of ALOHA.
pub const STATE_DIM: i64 = 14;
/// Action dimension of ALOHA.
pub const ACTION_DIM: i64 = 14;

/// The image backbone.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackboneKind {
    /// ResNet18 trunk (conv1 .. layer4, stride 32, 512 channels), trained
    /// from scratch (no pretrained weights can be downloaded here).
    Resnet18,
    /// A small CNN for CPU: per entry of [`ActConfig::cnn_channels`] one
    /// stride-2 3x3 convolution, then one residual 3x3 convolution, each
    /// with group norm and ReLU. Stride `2^stages`.
    SmallCnn,
}

/// Most actions a chunk may have.
pub const MAX_CHUNK_SIZE: i64 = 10_000;
/// Widest `d_model`, `latent_dim` or CNN layer.
pub const MAX_WIDTH: i64 = 8192;
/// Most attention heads.
pub const MAX_HEADS: i64 = 256;
/// Widest feed-forward layer.
pub const MAX_FEEDFORWARD: i64 = 65_536;
/// Most layers of each stack.
pub const MAX_LAYERS: i64 = 64;
/// Longest image side, in pixels.
pub const MAX_IMAGE_SIDE: i64 = 4096;
/// Most bytes of f32 weights an ACT may need (8 GB).
pub const MAX_WEIGHT_BYTES: u64 = 8_000_000_000;

/// The architecture of an ACT model. Everything needed to rebuild the same
/// variables lives here, so it is stored in every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActConfig {
    /// K: actions per predicted chunk (ACT: 100).
    pub chunk_size: i64,
    /// Transformer width.
    pub d_model: i64,
    /// Attention heads (must divide `d_model`).
    pub n_heads: i64,
    /// Hidden width of the feed-forward blocks.
    pub dim_feedforward: i64,
    /// Layers of the main transformer encoder.
    pub n_encoder_layers: i64,
    /// Layers of the transformer decoder (all of them are used).
    pub n_decoder_layers: i64,
    /// Layers of the CVAE encoder (training only).
    pub n_vae_encoder_layers: i64,
    /// Dimension of the style latent z (ACT: 32).
    pub latent_dim: i64,
    /// Dropout probability inside the transformers (training only).
    pub dropout: f64,
    /// Which image backbone.
    pub backbone: BackboneKind,
    /// Channels of the small CNN's stages (ignored for ResNet18).
    #[serde(default)]
    pub cnn_channels: Vec<i64>,
    /// Image height the model is trained and queried at.
    pub image_height: i64,
    /// Image width the model is trained and queried at.
    pub image_width: i64,
    /// Weight of the KL term (ACT: 10).
    pub kl_weight: f64,
    /// Append the normalised pixel coordinates (x and y in [-1, 1]) to the
    /// image as two more backbone input channels (CoordConv), so that image
    /// features carry where they are, not only what they see.
    #[serde(default)]
    pub coord_channels: bool,
    /// Per-channel mean of the images scaled to [0, 1]; the backbone sees
    /// `(x - image_mean) / image_std` (ImageNet's statistics unless a
    /// checkpoint says otherwise; LeRobot stores its own per policy).
    #[serde(default = "imagenet_mean", skip_serializing_if = "is_imagenet_mean")]
    pub image_mean: [f64; 3],
    /// Per-channel standard deviation of the images scaled to [0, 1].
    #[serde(default = "imagenet_std", skip_serializing_if = "is_imagenet_std")]
    pub image_std: [f64; 3],
    /// Batch norm always uses its running statistics and its affine terms
    /// are not trained (torchvision's `FrozenBatchNorm2d`, as in LeRobot's
    /// and the original ACT's ResNet18).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub frozen_batch_norm: bool,
    /// The model sees the scene rendered as it ships, with shadows and 4x
    /// MSAA, as gym-aloha renders it (so LeRobot's ALOHA datasets and the
    /// policies trained on them); off, without either, several times
    /// faster on a software renderer (this project's own recordings).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub render_as_shipped: bool,
}

/// ImageNet channel means, the default [`ActConfig::image_mean`].
pub const IMAGENET_MEAN: [f64; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations, the default [`ActConfig::image_std`].
pub const IMAGENET_STD: [f64; 3] = [0.229, 0.224, 0.225];

fn imagenet_mean() -> [f64; 3] {
    IMAGENET_MEAN
}

fn imagenet_std() -> [f64; 3] {
    IMAGENET_STD
}

// Checkpoints with the default statistics keep the config files they had
// before the statistics became settings.
fn is_imagenet_mean(v: &[f64; 3]) -> bool {
    *v == IMAGENET_MEAN
}

fn is_imagenet_std(v: &[f64; 3]) -> bool {
    *v == IMAGENET_STD
}

impl ActConfig {
    /// Checks the values for consistency.
    ///
    /// # Errors
    /// Names the first bad field.
    pub fn validate(&self) -> Result<()> {
        // Bounds first: a config must never make libtorch allocate without limit.
        for (field, value, most) in [
            ("chunk_size", self.chunk_size, MAX_CHUNK_SIZE),
            ("d_model", self.d_model, MAX_WIDTH),
            ("n_heads", self.n_heads, MAX_HEADS),
            ("dim_feedforward", self.dim_feedforward, MAX_FEEDFORWARD),
            ("n_encoder_layers", self.n_encoder_layers, MAX_LAYERS),
            ("n_decoder_layers", self.n_decoder_layers, MAX_LAYERS),
            ("n_vae_encoder_layers", self.n_vae_encoder_layers, MAX_LAYERS),
            ("latent_dim", self.latent_dim, MAX_WIDTH),
            ("image_height", self.image_height, MAX_IMAGE_SIDE),
            ("image_width", self.image_width, MAX_IMAGE_SIDE),
        ] {
            ensure!(
                (1..=most).contains(&value),
                "`{field}` = {value} is outside 1..={most}, the range this project builds an ACT for"
            );
        }
        ensure!(self.cnn_channels.len() <= MAX_LAYERS as usize, "`cnn_channels` has more than {MAX_LAYERS} layers");
        for &c in &self.cnn_channels {
            ensure!((1..=MAX_WIDTH).contains(&c), "`cnn_channels` holds {c}, outside 1..={MAX_WIDTH}");
        }
        let bytes = self.parameter_bound().saturating_mul(4);
        ensure!(
            bytes <= MAX_WEIGHT_BYTES,
            "the config's layers need about {:.1} GB of f32 weights, over the {:.0} GB this project allocates for \
             an ACT; check `d_model`, `dim_feedforward`, the layer counts and `chunk_size`",
            bytes as f64 / 1e9,
            MAX_WEIGHT_BYTES as f64 / 1e9
        );
        ensure!(self.chunk_size > 0, "chunk_size must be positive, got {}", self.chunk_size);
        ensure!(self.d_model > 0 && self.d_model % 2 == 0, "d_model must be positive and even, got {}", self.d_model);
        ensure!(
            self.n_heads > 0 && self.d_model % self.n_heads == 0,
            "n_heads {} must divide d_model {}",
            self.n_heads,
            self.d_model
        );
        ensure!(self.dim_feedforward > 0, "dim_feedforward must be positive");
        ensure!(self.n_encoder_layers > 0, "n_encoder_layers must be positive");
        ensure!(self.n_decoder_layers > 0, "n_decoder_layers must be positive");
        ensure!(self.n_vae_encoder_layers > 0, "n_vae_encoder_layers must be positive");
        ensure!(self.latent_dim > 0, "latent_dim must be positive");
        ensure!((0.0..1.0).contains(&self.dropout), "dropout must be in [0, 1), got {}", self.dropout);
        ensure!(self.kl_weight >= 0.0, "kl_weight must be non-negative");
        ensure!(self.image_mean.iter().all(|m| m.is_finite()), "image_mean must be finite, got {:?}", self.image_mean);
        ensure!(
            self.image_std.iter().all(|s| s.is_finite() && *s > 0.0),
            "image_std must be finite and positive, got {:?}",
            self.image_std
        );
        if self.backbone == BackboneKind::SmallCnn {
            ensure!(!self.cnn_channels.is_empty(), "the small_cnn backbone needs cnn_channels");
            ensure!(self.cnn_channels.iter().all(|&c| c > 0), "cnn_channels must be positive");
        }
        let (h, w) = self.feature_map_size();
        ensure!(
            h > 0 && w > 0,
            "images of {}x{} are too small for the backbone (stride {})",
            self.image_height,
            self.image_width,
            self.backbone_stride()
        );
        Ok(())
    }

    /// An upper bound on the parameter count, from the widths alone (so it
    /// can be checked before anything is allocated): attention and
    /// feed-forward per layer, the query and latent embeddings, the backbone.
    pub fn parameter_bound(&self) -> u64 {
        let (d, ff) = (self.d_model as u64, self.dim_feedforward as u64);
        let encoder_layer = 4 * d * d + 2 * d * ff + 8 * d;
        let decoder_layer = 8 * d * d + 2 * d * ff + 12 * d;
        let layers = (self.n_encoder_layers + self.n_vae_encoder_layers) as u64 * encoder_layer
            + self.n_decoder_layers as u64 * decoder_layer;
        let embeddings = (self.chunk_size as u64 + 4) * d + 2 * self.latent_dim as u64 * d + 64 * d;
        let cnn: u64 = std::iter::once(3)
            .chain(self.cnn_channels.iter().copied())
            .collect::<Vec<i64>>()
            .windows(2)
            .map(|w| 9 * w[0] as u64 * w[1] as u64)
            .sum();
        let resnet18 = 12_000_000 + 512 * d;
        layers + embeddings + cnn + resnet18
    }

    /// Total downsampling of the backbone.
    pub fn backbone_stride(&self) -> i64 {
        match self.backbone {
            BackboneKind::Resnet18 => 32,
            BackboneKind::SmallCnn => 1 << self.cnn_channels.len(),
        }
    }

    /// Channels of the backbone's input: RGB, plus x and y with
    /// [`ActConfig::coord_channels`].
    pub fn input_channels(&self) -> i64 {
        if self.coord_channels {
            5
        } else {
            3
        }
    }

    /// Channels of the backbone's feature map.
    pub fn backbone_channels(&self) -> i64 {
        match self.backbone {
            BackboneKind::Resnet18 => 512,
            BackboneKind::SmallCnn => *self.cnn_channels.last().unwrap_or(&0),
        }
    }

    /// Floating-point operations of one inference at batch `batch` (z = 0),
    /// counting 2 per multiply-add of every convolution, linear layer and
    /// attention matmul (the element-wise work is left out). For the
    /// reports' fraction of the core's peak.
    pub fn inference_flops(&self, batch: i64) -> f64 {
        let conv = |c_in: i64, c_out: i64, k: i64, h: i64, w: i64| 2.0 * (c_in * c_out * k * k * h * w) as f64;
        let half = |n: i64| (n + 1) / 2;
        let (mut h, mut w) = (self.image_height, self.image_width);
        let mut flops = 0.0;
        match self.backbone {
            BackboneKind::SmallCnn => {
                let mut c_in = self.input_channels();
                for &c in &self.cnn_channels {
                    (h, w) = (half(h), half(w));
                    flops += conv(c_in, c, 3, h, w) + conv(c, c, 3, h, w);
                    c_in = c;
                }
            }
            BackboneKind::Resnet18 => {
                (h, w) = (half(h), half(w));
                flops += conv(self.input_channels(), 64, 7, h, w);
                (h, w) = (half(h), half(w)); // max pool
                let mut c_in = 64;
                for (layer, c) in [64, 128, 256, 512].into_iter().enumerate() {
                    if layer > 0 {
                        (h, w) = (half(h), half(w));
                    }
                    flops += conv(c_in, c, 3, h, w) + 3.0 * conv(c, c, 3, h, w);
                    if c_in != c {
                        flops += conv(c_in, c, 1, h, w);
                    }
                    c_in = c;
                }
            }
        }
        let (d, ff, k) = (self.d_model as f64, self.dim_feedforward as f64, self.chunk_size as f64);
        let n = self.image_tokens() as f64;
        let l = n + 2.0;
        flops += 2.0 * self.backbone_channels() as f64 * d * n; // input projection
        flops += 2.0 * STATE_DIM as f64 * d; // joint-state token
        let encoder_layer = 8.0 * l * d * d + 4.0 * l * d * ff + 4.0 * l * l * d;
        let decoder_layer = (8.0 * k * d * d + 4.0 * k * k * d)
            + (4.0 * k * d * d + 4.0 * l * d * d + 4.0 * k * l * d)
            + 4.0 * k * d * ff;
        flops += self.n_encoder_layers as f64 * encoder_layer + self.n_decoder_layers as f64 * decoder_layer;
        flops += 2.0 * k * d * ACTION_DIM as f64; // action head
        flops * batch as f64
    }

    /// (h, w) of the backbone's feature map for the configured image size.
    pub fn feature_map_size(&self) -> (i64, i64) {
        match self.backbone {
            // conv1 (stride 2, pad 3, k 7), max-pool (stride 2, pad 1, k 3),
            // then three stride-2 stages with pad 1, k 3.
            BackboneKind::Resnet18 => {
                let f = |mut n: i64| {
                    n = (n + 2 * 3 - 7) / 2 + 1;
                    for _ in 0..4 {
                        n = (n + 2 - 3) / 2 + 1;
                    }
                    n
                };
                (f(self.image_height), f(self.image_width))
            }
            BackboneKind::SmallCnn => {
                let f = |mut n: i64| {
                    for _ in 0..self.cnn_channels.len() {
                        n = (n + 2 - 3) / 2 + 1;
                    }
                    n
                };
                (f(self.image_height), f(self.image_width))
            }
        }
    }

    /// Number of image tokens N = h * w of the feature map.
    pub fn image_tokens(&self) -> i64 {
        let (h, w) = self.feature_map_size();
        h * w
    }

    /// How the simulation renders the images this model is queried with.
    pub fn render_settings(&self) -> crate::sim::env::RenderSettings {
        let (h, w) = (self.image_height as usize, self.image_width as usize);
        if self.render_as_shipped {
            crate::sim::env::RenderSettings::as_shipped(h, w)
        } else {
            crate::sim::env::RenderSettings::plain(h, w)
        }
    }

    /// Width of the selector features: 3 * d_model.
    pub fn feature_dim(&self) -> i64 {
        3 * self.d_model
    }
}

/// Optimisation settings of `train-act`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Samples per batch.
    pub batch_size: usize,
    /// AdamW learning rate of everything but the backbone.
    pub lr: f64,
    /// AdamW learning rate of the backbone.
    pub lr_backbone: f64,
    /// AdamW decoupled weight decay (ACT: 1e-4).
    pub weight_decay: f64,
    /// Training length in epochs; one epoch is `ceil(train episodes / batch_size)`
    /// steps (each sample draws one random start step of one episode, as ACT).
    pub epochs: usize,
    /// When set, the training length in steps (overrides `epochs`).
    #[serde(default)]
    pub max_steps: Option<usize>,
    /// Validate (and maybe keep the best checkpoint) every this many steps.
    pub validate_every: usize,
    /// Write the resumable checkpoint every this many steps.
    pub checkpoint_every: usize,
    /// Batches of the fixed validation set.
    pub val_batches: usize,
    /// Fraction of episodes held out for validation (split by episode).
    pub val_fraction: f64,
    /// Seed of the split, the batches, the initialisation and the noise.
    pub seed: u64,
    /// Store checkpoint weights as f16 (halves the file size).
    #[serde(default)]
    pub f16_weights: bool,
    /// Steps of linear learning-rate warm-up from 0 (0: none).
    #[serde(default)]
    pub warmup_steps: usize,
    /// When set, the learning rate follows a cosine from its peak down to
    /// this fraction of it at the last step; when unset it stays constant
    /// (ACT's schedule).
    #[serde(default)]
    pub final_lr_fraction: Option<f64>,
    /// Share of training samples whose start step is drawn from the first
    /// [`TrainConfig::early_start_steps`] steps of the episode instead of
    /// all of it (0: ACT's uniform sampling). Only the image tells where the
    /// cube is before the arm moves, and the first chunk of every episode is
    /// queried there.
    #[serde(default)]
    pub early_start_fraction: f64,
    /// How many first steps count as early (see `early_start_fraction`).
    #[serde(default)]
    pub early_start_steps: usize,
}

impl TrainConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// Names the first bad field.
    pub fn validate(&self) -> Result<()> {
        ensure!(self.batch_size > 0, "batch_size must be positive");
        ensure!(self.lr > 0.0 && self.lr_backbone >= 0.0, "learning rates must be positive");
        ensure!(self.weight_decay >= 0.0, "weight_decay must be non-negative");
        ensure!(
            self.validate_every > 0 && self.checkpoint_every > 0,
            "validate_every and checkpoint_every must be positive"
        );
        ensure!(self.val_batches > 0, "val_batches must be positive");
        ensure!((0.0..1.0).contains(&self.val_fraction), "val_fraction must be in [0, 1)");
        ensure!(
            (0.0..=1.0).contains(&self.early_start_fraction),
            "early_start_fraction must be in [0, 1], got {}",
            self.early_start_fraction
        );
        ensure!(
            self.early_start_fraction == 0.0 || self.early_start_steps > 0,
            "early_start_fraction needs early_start_steps > 0"
        );
        if let Some(f) = self.final_lr_fraction {
            ensure!((0.0..=1.0).contains(&f), "final_lr_fraction must be in [0, 1], got {f}");
        }
        Ok(())
    }

    /// The learning-rate multiplier of the step after `step` steps of a
    /// `total`-step run: linear warm-up, then constant or cosine decay.
    pub fn lr_scale(&self, step: usize, total: usize) -> f64 {
        if step < self.warmup_steps {
            return (step + 1) as f64 / self.warmup_steps as f64;
        }
        match self.final_lr_fraction {
            None => 1.0,
            Some(last) => {
                let span = total.saturating_sub(self.warmup_steps).max(1) as f64;
                let progress = ((step - self.warmup_steps) as f64 / span).min(1.0);
                last + (1.0 - last) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
            }
        }
    }

    /// Training length in steps for `train_episodes` training episodes.
    pub fn total_steps(&self, train_episodes: usize) -> usize {
        self.max_steps.unwrap_or_else(|| self.epochs * train_episodes.div_ceil(self.batch_size).max(1))
    }
}

/// A preset file: `[model]` ([`ActConfig`]) and `[train]` ([`TrainConfig`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preset {
    /// What the preset is for and why its values were chosen.
    #[serde(default)]
    pub description: String,
    /// The architecture.
    pub model: ActConfig,
    /// The optimisation.
    pub train: TrainConfig,
}

impl Preset {
    /// Parses preset TOML text; `origin` names it in errors.
    ///
    /// # Errors
    /// Fails on bad TOML, unknown or missing keys, or invalid values.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        let json = crate::presets::toml_to_json(text, origin)?;
        let preset: Preset = serde_json::from_value(json).with_context(|| format!("{origin}: bad preset"))?;
        preset.model.validate().with_context(|| format!("{origin}: [model]"))?;
        preset.train.validate().with_context(|| format!("{origin}: [train]"))?;
        Ok(preset)
    }

    /// Loads a preset by name (`smoke`, `cpu`, `paper`: shipped in the
    /// binary, see [`crate::presets`]) or by path to a TOML file.
    ///
    /// # Errors
    /// Fails when the name is unknown, or the file is missing or invalid.
    pub fn load(name_or_path: &str) -> Result<Self> {
        let (text, origin) = crate::presets::text(crate::presets::Family::Act, name_or_path)?;
        Self::from_toml(&text, &origin)
    }
}
