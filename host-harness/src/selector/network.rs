//! Actor and critic. Both: optional per-feature normalisation, three blocks of
//! Linear -> ReLU -> Dropout, then a head (C logits for the actor, one value
//! for the critic). The actor is exactly selector-core's network, so its
//! weights export one-to-one (dropout is identity at inference).
//!
//! Dropout is active in PPO updates (`train = true`) and identity when
//! collecting rollouts (`train = false`), so the log-probabilities recorded in
//! rollouts are those of the network that gets exported.

use anyhow::{bail, Result};
use selector_core::{FeatureSet, Profile};

use crate::execution::ExecutionMode;
use tch::nn::{self, Init, LinearConfig, Module};
use tch::{Kind, Tensor};

/// Shapes and regularisation of the selector.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SelectorConfig {
    /// D: 3 x ACT's d_model.
    pub input_dim: usize,
    /// H (the paper: 512).
    pub hidden_dim: usize,
    /// Candidate chunk lengths k' (the paper: 1, 30, 50, 70, 90, 100).
    pub candidates: Vec<u16>,
    /// K, ACT's chunk length.
    pub chunk_len: u16,
    /// Dropout probability in the hidden blocks.
    pub dropout: f64,
    /// How the chosen k' actions run (plain, or ensembled with the earlier
    /// chunks' remainders); recorded in the exported image.
    #[serde(default)]
    pub execution: ExecutionMode,
    /// Whether the input adds the chunk features (3 per candidate, computed
    /// from ACT's chunk) after ACT's encoder features; D includes them.
    #[serde(default)]
    pub chunk_features: bool,
}

impl SelectorConfig {
    /// The paper's selector for a given d_model.
    pub fn paper(d_model: usize) -> Self {
        SelectorConfig {
            input_dim: 3 * d_model,
            hidden_dim: 512,
            candidates: selector_core::PAPER_CANDIDATES.to_vec(),
            chunk_len: selector_core::PAPER_CHUNK_LEN,
            dropout: 0.1,
            execution: ExecutionMode::Plain,
            chunk_features: false,
        }
    }

    /// The image profile these settings export to.
    pub fn profile(&self) -> Profile {
        let features = if self.chunk_features { FeatureSet::EncoderAndChunk } else { FeatureSet::Encoder };
        Profile { execution: self.execution.core(), features }
    }

    /// Inputs from ACT's encoder: D less the chunk features.
    pub fn encoder_dim(&self) -> usize {
        self.input_dim.saturating_sub(self.profile().features.chunk_inputs(self.candidates.len()))
    }
}

/// Per-feature mean and std (population, accumulated in f64) of `rows`,
/// each `d` features: the normalisation [`SelectorNet::set_normalization`] takes.
pub fn feature_moments<'a>(rows: impl IntoIterator<Item = &'a [f32]>, d: usize) -> (Vec<f32>, Vec<f32>) {
    let mut mean = vec![0f64; d];
    let mut sq = vec![0f64; d];
    let mut count = 0usize;
    for row in rows {
        for j in 0..d {
            mean[j] += row[j] as f64;
            sq[j] += (row[j] as f64).powi(2);
        }
        count += 1;
    }
    let n = count.max(1) as f64;
    let mean32 = mean.iter().map(|m| (m / n) as f32).collect();
    let std32 = mean.iter().zip(&sq).map(|(m, s)| ((s / n - (m / n).powi(2)).max(0.0)).sqrt() as f32).collect();
    (mean32, std32)
}

/// Three hidden blocks and a head.
struct Tower {
    hidden: Vec<nn::Linear>,
    head: nn::Linear,
}

fn linear(path: nn::Path, in_dim: usize, out_dim: usize, gain: f64) -> nn::Linear {
    let config = LinearConfig { ws_init: Init::Orthogonal { gain }, bs_init: Some(Init::Const(0.0)), bias: true };
    nn::linear(path, in_dim as i64, out_dim as i64, config)
}

impl Tower {
    /// Orthogonal init (CleanRL): gain sqrt(2) in the body, `head_gain` on the head.
    fn new(path: &nn::Path, config: &SelectorConfig, out_dim: usize, head_gain: f64) -> Self {
        let (d, h) = (config.input_dim, config.hidden_dim);
        let gain = 2f64.sqrt();
        let hidden =
            vec![linear(path / "l0", d, h, gain), linear(path / "l1", h, h, gain), linear(path / "l2", h, h, gain)];
        Tower { hidden, head: linear(path / "head", h, out_dim, head_gain) }
    }

    /// [B, D] -> [B, out].
    fn forward(&self, x: &Tensor, dropout: f64, train: bool) -> Tensor {
        let mut h = x.shallow_clone();
        for layer in &self.hidden {
            h = layer.forward(&h).relu().dropout(dropout, train);
        }
        self.head.forward(&h)
    }
}

/// The actor-critic.
pub struct SelectorNet {
    /// Its configuration.
    pub config: SelectorConfig,
    norm_mean: Tensor,
    norm_std: Tensor,
    actor: Tower,
    critic: Tower,
}

impl SelectorNet {
    /// A freshly initialised network under `path` (normalisation: identity).
    pub fn new(path: &nn::Path, config: SelectorConfig) -> Result<Self> {
        if config.candidates.is_empty() || config.input_dim == 0 || config.hidden_dim == 0 {
            bail!("selector config needs D, H > 0 and at least one candidate: {config:?}");
        }
        let d = config.input_dim as i64;
        let norm_mean = path.zeros_no_train("norm_mean", &[d]);
        let norm_std = path.ones_no_train("norm_std", &[d]);
        let actor = Tower::new(&(path / "actor"), &config, config.candidates.len(), 0.01);
        let critic = Tower::new(&(path / "critic"), &config, 1, 1.0);
        Ok(SelectorNet { config, norm_mean, norm_std, actor, critic })
    }

    /// Sets the per-feature normalisation from feature statistics (std >= 1e-2).
    pub fn set_normalization(&mut self, mean: &[f32], std: &[f32]) -> Result<()> {
        let d = self.config.input_dim;
        if mean.len() != d || std.len() != d {
            bail!("normalisation needs {d} means and stds, got {} and {}", mean.len(), std.len());
        }
        let std: Vec<f32> = std.iter().map(|s| s.max(1e-2)).collect();
        tch::no_grad(|| {
            self.norm_mean.copy_(&Tensor::from_slice(mean));
            self.norm_std.copy_(&Tensor::from_slice(&std));
        });
        Ok(())
    }

    fn normalize(&self, x: &Tensor) -> Tensor {
        (x - &self.norm_mean) / &self.norm_std
    }

    /// Actor logits, [B, D] -> [B, C].
    pub fn logits(&self, x: &Tensor, train: bool) -> Tensor {
        self.actor.forward(&self.normalize(x), self.config.dropout, train)
    }

    /// Critic values, [B, D] -> [B].
    pub fn value(&self, x: &Tensor, train: bool) -> Tensor {
        self.critic.forward(&self.normalize(x), self.config.dropout, train).squeeze_dim(-1)
    }

    /// Samples candidate indices from the actor (dropout off): returns
    /// (indices [B] i64, log-probs [B], values [B]).
    pub fn act(&self, x: &Tensor) -> (Tensor, Tensor, Tensor) {
        tch::no_grad(|| {
            let logits = self.logits(x, false);
            let index = logits.softmax(-1, Kind::Float).multinomial(1, true).squeeze_dim(-1);
            let log_prob = logits.log_softmax(-1, Kind::Float).gather(-1, &index.unsqueeze(-1), false).squeeze_dim(-1);
            (index, log_prob, self.value(x, false))
        })
    }

    /// Adds `bias` (one per candidate) to the actor head's bias: a fixed
    /// preference between candidates that the exported image keeps.
    ///
    /// # Errors
    /// `bias` does not hold one value per candidate.
    pub fn add_to_head_bias(&mut self, bias: &[f32]) -> Result<()> {
        let c = self.config.candidates.len();
        if bias.len() != c {
            bail!("the head bias needs {c} values, got {}", bias.len());
        }
        let Some(head) = self.actor.head.bs.as_mut() else { bail!("the actor's head has no bias") };
        tch::no_grad(|| {
            let _ = head.g_add_(&Tensor::from_slice(bias));
        });
        Ok(())
    }

    /// The normalisation, as (mean, std).
    pub fn normalization(&self) -> (Tensor, Tensor) {
        (self.norm_mean.shallow_clone(), self.norm_std.shallow_clone())
    }

    /// The actor's linear layers, hidden then head: (weight [out, in], bias [out]).
    pub fn actor_layers(&self) -> Vec<(Tensor, Tensor)> {
        self.actor
            .hidden
            .iter()
            .chain(std::iter::once(&self.actor.head))
            .map(|l| {
                (
                    l.ws.shallow_clone(),
                    l.bs.as_ref()
                        .map(Tensor::shallow_clone)
                        .unwrap_or_else(|| l.ws.zeros_like().sum_dim_intlist(1, false, Kind::Float)),
                )
            })
            .collect()
    }
}
