//! ACT's transformer layers: multi-head attention, the feed-forward block,
//! and the post-norm encoder and decoder layers (DETR's layout: position
//! embeddings added to queries and keys). Shapes: B = batch, L = sequence,
//! d = d_model, H = heads.

use tch::nn;
use tch::{Kind, Tensor};

use super::config::ActConfig;
use super::kernels::Pass;

/// Multi-head scaled dot-product attention with separate q, k, v and output
/// projections.
#[derive(Debug)]
pub(super) struct MultiHeadAttention {
    q: nn::Linear,
    k: nn::Linear,
    v: nn::Linear,
    out: nn::Linear,
    n_heads: i64,
    head_dim: i64,
    dropout: f64,
}

impl MultiHeadAttention {
    pub(super) fn new(p: nn::Path, d: i64, n_heads: i64, dropout: f64) -> Self {
        let lin = |name: &str| nn::linear(&p / name, d, d, Default::default());
        Self { q: lin("q"), k: lin("k"), v: lin("v"), out: lin("out"), n_heads, head_dim: d / n_heads, dropout }
    }

    /// query [B, Lq, d], key and value [B, Lk, d], key_padding [B, Lk] bool
    /// (true: the key is ignored) -> [B, Lq, d].
    pub(super) fn forward(
        &self,
        query: &Tensor,
        key: &Tensor,
        value: &Tensor,
        key_padding: Option<&Tensor>,
        pass: Pass,
    ) -> Tensor {
        let (b, lq, d) = query.size3().expect("attention query is [B, Lq, d]");
        let lk = key.size()[1];
        let heads = |x: Tensor, l: i64| x.view([b, l, self.n_heads, self.head_dim]).transpose(1, 2); // [B, H, l, d/H]
        let q = heads(pass.linear(query, &self.q), lq);
        let k = heads(pass.linear(key, &self.k), lk);
        let v = heads(pass.linear(value, &self.v), lk);
        let mut scores = q.matmul(&k.transpose(-2, -1)) * (1.0 / (self.head_dim as f64).sqrt()); // [B, H, Lq, Lk]
        if let Some(mask) = key_padding {
            scores = scores.masked_fill(&mask.view([b, 1, 1, lk]), f64::NEG_INFINITY);
        }
        let weights = scores.softmax(-1, Kind::Float).dropout(self.dropout, pass.is_train()); // [B, H, Lq, Lk]
        let context = weights.matmul(&v); // [B, H, Lq, d/H]
        pass.linear(&context.transpose(1, 2).contiguous().view([b, lq, d]), &self.out)
    }
}

/// Linear -> ReLU -> dropout -> Linear.
#[derive(Debug)]
pub(super) struct FeedForward {
    fc1: nn::Linear,
    fc2: nn::Linear,
    dropout: f64,
}

impl FeedForward {
    pub(super) fn new(p: nn::Path, d: i64, hidden: i64, dropout: f64) -> Self {
        Self {
            fc1: nn::linear(&p / "fc1", d, hidden, Default::default()),
            fc2: nn::linear(&p / "fc2", hidden, d, Default::default()),
            dropout,
        }
    }

    /// x [B, L, d] -> [B, L, d].
    pub(super) fn forward(&self, x: &Tensor, pass: Pass) -> Tensor {
        pass.linear(&pass.linear(x, &self.fc1).relu().dropout(self.dropout, pass.is_train()), &self.fc2)
    }
}

/// A post-norm transformer encoder layer.
#[derive(Debug)]
pub(super) struct EncoderLayer {
    self_attn: MultiHeadAttention,
    ff: FeedForward,
    norm1: nn::LayerNorm,
    norm2: nn::LayerNorm,
    dropout: f64,
}

impl EncoderLayer {
    pub(super) fn new(p: nn::Path, c: &ActConfig) -> Self {
        let d = c.d_model;
        Self {
            self_attn: MultiHeadAttention::new(&p / "self_attn", d, c.n_heads, c.dropout),
            ff: FeedForward::new(&p / "ff", d, c.dim_feedforward, c.dropout),
            norm1: nn::layer_norm(&p / "norm1", vec![d], Default::default()),
            norm2: nn::layer_norm(&p / "norm2", vec![d], Default::default()),
            dropout: c.dropout,
        }
    }

    /// x [B, L, d], pos [L, d] (added to queries and keys), key_padding
    /// [B, L] -> [B, L, d].
    pub(super) fn forward(&self, x: &Tensor, pos: &Tensor, key_padding: Option<&Tensor>, pass: Pass) -> Tensor {
        let qk = x + pos;
        let attended = self.self_attn.forward(&qk, &qk, x, key_padding, pass);
        let x = (x + attended.dropout(self.dropout, pass.is_train())).apply(&self.norm1);
        let ff = self.ff.forward(&x, pass);
        (&x + ff.dropout(self.dropout, pass.is_train())).apply(&self.norm2)
    }
}

/// A post-norm transformer decoder layer: self-attention over the queries,
/// cross-attention to the encoder memory, feed-forward.
#[derive(Debug)]
pub(super) struct DecoderLayer {
    self_attn: MultiHeadAttention,
    cross_attn: MultiHeadAttention,
    ff: FeedForward,
    norm1: nn::LayerNorm,
    norm2: nn::LayerNorm,
    norm3: nn::LayerNorm,
    dropout: f64,
}

impl DecoderLayer {
    pub(super) fn new(p: nn::Path, c: &ActConfig) -> Self {
        let d = c.d_model;
        let norm = |name: &str| nn::layer_norm(&p / name, vec![d], Default::default());
        Self {
            self_attn: MultiHeadAttention::new(&p / "self_attn", d, c.n_heads, c.dropout),
            cross_attn: MultiHeadAttention::new(&p / "cross_attn", d, c.n_heads, c.dropout),
            ff: FeedForward::new(&p / "ff", d, c.dim_feedforward, c.dropout),
            norm1: norm("norm1"),
            norm2: norm("norm2"),
            norm3: norm("norm3"),
            dropout: c.dropout,
        }
    }

    /// tgt [B, K, d], query_pos [K, d], memory [B, M, d], memory_pos [M, d]
    /// -> [B, K, d].
    pub(super) fn forward(
        &self,
        tgt: &Tensor,
        query_pos: &Tensor,
        memory: &Tensor,
        memory_pos: &Tensor,
        pass: Pass,
    ) -> Tensor {
        let q = tgt + query_pos;
        let attended = self.self_attn.forward(&q, &q, tgt, None, pass);
        let tgt = (tgt + attended.dropout(self.dropout, pass.is_train())).apply(&self.norm1);
        let keys = memory + memory_pos;
        let crossed = self.cross_attn.forward(&(&tgt + query_pos), &keys, memory, None, pass);
        let tgt = (&tgt + crossed.dropout(self.dropout, pass.is_train())).apply(&self.norm2);
        let ff = self.ff.forward(&tgt, pass);
        (&tgt + ff.dropout(self.dropout, pass.is_train())).apply(&self.norm3)
    }
}
