//! ACT's inference graph as an ONNX model, for other runtimes (ONNX Runtime,
//! OpenVINO) to run the same network on the same weights: what
//! [`super::ActModel::forward_inference`] computes with z = 0, at a fixed
//! batch size.
//!
//! Inputs: `qpos` [B, 14] f32 (normalised, as the model takes it) and
//! `images` [B, H, W, 3] u8. Outputs: `actions` [B, K, 14] (normalised)
//! and `memory` [B, 2 + N, d] (the encoder output the selector reads).
//! Opset 17; the protobuf is written here (no ONNX library), with the few
//! message fields the graph needs.

use std::collections::HashMap;

use anyhow::{ensure, Context, Result};
use tch::{Kind, Tensor};

use super::backbone::group_norm_groups;
use super::config::{ActConfig, BackboneKind, ACTION_DIM, STATE_DIM};
use super::model::sine_position_embedding_2d;
use super::policy::ActPolicy;

/// The ONNX operator set the graph uses.
pub const OPSET: i64 = 17;
/// ONNX's IR version for opset 17.
const IR_VERSION: u64 = 8;

/// ONNX's element types (TensorProto.DataType).
#[derive(Debug, Clone, Copy)]
enum ElemType {
    Float = 1,
    Uint8 = 2,
    Int64 = 7,
}

/// Protobuf's wire encoding, the parts ONNX's messages need.
mod wire {
    /// Appends `v` as a varint.
    pub fn varint(buf: &mut Vec<u8>, mut v: u64) {
        while v >= 0x80 {
            buf.push((v as u8) | 0x80);
            v >>= 7;
        }
        buf.push(v as u8);
    }

    /// A varint field (wire type 0).
    pub fn int(buf: &mut Vec<u8>, field: u32, v: u64) {
        varint(buf, u64::from(field) << 3);
        varint(buf, v);
    }

    /// A length-delimited field (wire type 2): bytes, a string or a message.
    pub fn bytes(buf: &mut Vec<u8>, field: u32, data: &[u8]) {
        varint(buf, u64::from(field) << 3 | 2);
        varint(buf, data.len() as u64);
        buf.extend_from_slice(data);
    }

    /// A 32-bit field (wire type 5): a float.
    pub fn float(buf: &mut Vec<u8>, field: u32, v: f32) {
        varint(buf, u64::from(field) << 3 | 5);
        buf.extend_from_slice(&v.to_le_bytes());
    }
}

/// A node attribute (AttributeProto).
enum Attr {
    Int(&'static str, i64),
    Float(&'static str, f32),
    Ints(&'static str, Vec<i64>),
}

impl Attr {
    fn encode(&self) -> Vec<u8> {
        let mut b = Vec::new();
        match self {
            Attr::Int(name, v) => {
                wire::bytes(&mut b, 1, name.as_bytes());
                wire::int(&mut b, 3, *v as u64);
                wire::int(&mut b, 20, 2); // INT
            }
            Attr::Float(name, v) => {
                wire::bytes(&mut b, 1, name.as_bytes());
                wire::float(&mut b, 2, *v);
                wire::int(&mut b, 20, 1); // FLOAT
            }
            Attr::Ints(name, vs) => {
                wire::bytes(&mut b, 1, name.as_bytes());
                for v in vs {
                    wire::int(&mut b, 8, *v as u64);
                }
                wire::int(&mut b, 20, 7); // INTS
            }
        }
        b
    }
}

/// A ValueInfoProto: a graph input or output with its type and shape.
fn value_info(name: &str, elem: ElemType, dims: &[i64]) -> Vec<u8> {
    let mut shape = Vec::new();
    for &d in dims {
        let mut dim = Vec::new();
        wire::int(&mut dim, 1, d as u64);
        wire::bytes(&mut shape, 1, &dim);
    }
    let mut tensor_type = Vec::new();
    wire::int(&mut tensor_type, 1, elem as u64);
    wire::bytes(&mut tensor_type, 2, &shape);
    let mut type_proto = Vec::new();
    wire::bytes(&mut type_proto, 1, &tensor_type);
    let mut b = Vec::new();
    wire::bytes(&mut b, 1, name.as_bytes());
    wire::bytes(&mut b, 2, &type_proto);
    b
}

/// The graph under construction: nodes and initializers, each encoded.
struct Graph {
    nodes: Vec<Vec<u8>>,
    initializers: Vec<Vec<u8>>,
    next: usize,
}

impl Graph {
    fn new() -> Self {
        Self { nodes: Vec::new(), initializers: Vec::new(), next: 0 }
    }

    /// A fresh value name.
    fn fresh(&mut self, hint: &str) -> String {
        self.next += 1;
        format!("{hint}_{}", self.next)
    }

    /// An initializer from raw little-endian data.
    fn raw(&mut self, hint: &str, elem: ElemType, dims: &[i64], data: &[u8]) -> String {
        let name = self.fresh(hint);
        let mut b = Vec::new();
        for &d in dims {
            wire::int(&mut b, 1, d as u64);
        }
        wire::int(&mut b, 2, elem as u64);
        wire::bytes(&mut b, 8, name.as_bytes());
        wire::bytes(&mut b, 9, data);
        self.initializers.push(b);
        name
    }

    /// An f32 initializer with `t`'s shape and values.
    fn constant(&mut self, hint: &str, t: &Tensor) -> String {
        let t = t.to_kind(Kind::Float).contiguous();
        let values = Vec::<f32>::try_from(t.view(-1)).expect("a contiguous f32 tensor converts to a Vec<f32>");
        let data: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.raw(hint, ElemType::Float, &t.size(), &data)
    }

    /// An i64 vector initializer (a shape for Reshape).
    fn shape(&mut self, dims: &[i64]) -> String {
        let data: Vec<u8> = dims.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.raw("shape", ElemType::Int64, &[dims.len() as i64], &data)
    }

    /// Appends a node; returns its (single) output's name.
    fn op(&mut self, op_type: &str, inputs: &[&str], attrs: &[Attr]) -> String {
        let output = self.fresh(op_type);
        let mut b = Vec::new();
        for input in inputs {
            wire::bytes(&mut b, 1, input.as_bytes());
        }
        wire::bytes(&mut b, 2, output.as_bytes());
        wire::bytes(&mut b, 3, output.as_bytes());
        wire::bytes(&mut b, 4, op_type.as_bytes());
        for a in attrs {
            wire::bytes(&mut b, 5, &a.encode());
        }
        self.nodes.push(b);
        output
    }

    /// The ModelProto bytes, with `outputs` renamed to their public names.
    fn finish(mut self, inputs: &[Vec<u8>], outputs: &[(&str, &str, Vec<i64>)]) -> Vec<u8> {
        let mut graph = Vec::new();
        for (value, public, _) in outputs {
            let mut b = Vec::new();
            wire::bytes(&mut b, 1, value.as_bytes());
            wire::bytes(&mut b, 2, public.as_bytes());
            wire::bytes(&mut b, 3, public.as_bytes());
            wire::bytes(&mut b, 4, b"Identity");
            self.nodes.push(b);
        }
        for n in &self.nodes {
            wire::bytes(&mut graph, 1, n);
        }
        wire::bytes(&mut graph, 2, b"act_inference");
        for i in &self.initializers {
            wire::bytes(&mut graph, 5, i);
        }
        for i in inputs {
            wire::bytes(&mut graph, 11, i);
        }
        for (_, public, dims) in outputs {
            wire::bytes(&mut graph, 12, &value_info(public, ElemType::Float, dims));
        }
        let mut opset = Vec::new();
        wire::bytes(&mut opset, 1, b"");
        wire::int(&mut opset, 2, OPSET as u64);
        let mut model = Vec::new();
        wire::int(&mut model, 1, IR_VERSION);
        wire::bytes(&mut model, 2, b"host-harness");
        wire::bytes(&mut model, 3, env!("CARGO_PKG_VERSION").as_bytes());
        wire::bytes(&mut model, 7, &graph);
        wire::bytes(&mut model, 8, &opset);
        model
    }
}

/// The model's variables by name, and the graph that reads them.
struct Builder<'a> {
    g: Graph,
    vars: HashMap<String, Tensor>,
    config: &'a ActConfig,
    batch: i64,
}

impl Builder<'_> {
    fn var(&self, name: &str) -> Result<&Tensor> {
        self.vars.get(name).with_context(|| format!("the model has no variable {name}"))
    }

    /// A variable as an initializer.
    fn weight(&mut self, name: &str) -> Result<String> {
        let t = self.var(name)?.shallow_clone();
        Ok(self.g.constant(name, &t))
    }

    /// `x @ W^T + b` of the linear layer `prefix` (W stored transposed).
    fn linear(&mut self, x: &str, prefix: &str) -> Result<String> {
        let wt = self.var(&format!("{prefix}.weight"))?.transpose(0, 1);
        let wt = self.g.constant(prefix, &wt);
        let b = self.weight(&format!("{prefix}.bias"))?;
        let y = self.g.op("MatMul", &[x, &wt], &[]);
        Ok(self.g.op("Add", &[&y, &b], &[]))
    }

    /// Layer norm over the last axis (eps 1e-5, tch's default).
    fn layer_norm(&mut self, x: &str, prefix: &str) -> Result<String> {
        let w = self.weight(&format!("{prefix}.weight"))?;
        let b = self.weight(&format!("{prefix}.bias"))?;
        Ok(self.g.op("LayerNormalization", &[x, &w, &b], &[Attr::Int("axis", -1), Attr::Float("epsilon", 1e-5)]))
    }

    /// The post-norm residual step: layer norm `prefix` of `x + y`.
    fn add_norm(&mut self, x: &str, y: &str, prefix: &str) -> Result<String> {
        let sum = self.g.op("Add", &[x, y], &[]);
        self.layer_norm(&sum, prefix)
    }

    /// A k x k convolution of the layer `prefix` (bias if the model has one).
    fn conv(&mut self, x: &str, prefix: &str, stride: i64, padding: i64) -> Result<String> {
        let weight = self.var(&format!("{prefix}.weight"))?.shallow_clone();
        let k = weight.size()[2];
        let w = self.g.constant(prefix, &weight);
        let mut inputs = vec![x.to_string(), w];
        if self.vars.contains_key(&format!("{prefix}.bias")) {
            inputs.push(self.weight(&format!("{prefix}.bias"))?);
        }
        let refs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        Ok(self.g.op(
            "Conv",
            &refs,
            &[
                Attr::Ints("kernel_shape", vec![k, k]),
                Attr::Ints("strides", vec![stride, stride]),
                Attr::Ints("pads", vec![padding; 4]),
            ],
        ))
    }

    /// Group norm of `x` [B, C, h, w] (eps 1e-5): instance norm over
    /// [B, G, C/G * h * w], then the per-channel affine terms.
    fn group_norm(&mut self, x: &str, prefix: &str, channels: i64, hw: (i64, i64)) -> Result<String> {
        let groups = group_norm_groups(channels);
        let grouped = self.g.shape(&[self.batch, groups, -1]);
        let y = self.g.op("Reshape", &[x, &grouped], &[]);
        let ones = self.g.constant("gn_scale", &Tensor::ones([groups], (Kind::Float, tch::Device::Cpu)));
        let zeros = self.g.constant("gn_bias", &Tensor::zeros([groups], (Kind::Float, tch::Device::Cpu)));
        let y = self.g.op("InstanceNormalization", &[&y, &ones, &zeros], &[Attr::Float("epsilon", 1e-5)]);
        let back = self.g.shape(&[self.batch, channels, hw.0, hw.1]);
        let y = self.g.op("Reshape", &[&y, &back], &[]);
        let w = self.var(&format!("{prefix}.weight"))?.view([1, channels, 1, 1]);
        let b = self.var(&format!("{prefix}.bias"))?.view([1, channels, 1, 1]);
        let (w, b) = (self.g.constant(prefix, &w), self.g.constant(prefix, &b));
        let y = self.g.op("Mul", &[&y, &w], &[]);
        Ok(self.g.op("Add", &[&y, &b], &[]))
    }

    /// Inference batch norm of the layer `prefix` (running statistics, eps 1e-5).
    fn batch_norm(&mut self, x: &str, prefix: &str) -> Result<String> {
        let names = ["weight", "bias", "running_mean", "running_var"].map(|n| format!("{prefix}.{n}"));
        let mut inputs = vec![x.to_string()];
        for n in &names {
            inputs.push(self.weight(n)?);
        }
        let refs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        Ok(self.g.op("BatchNormalization", &refs, &[Attr::Float("epsilon", 1e-5)]))
    }

    /// The image backbone: [B, C_in, H, W] -> ([B, C, h, w], C, (h, w)).
    fn backbone(&mut self, x: &str) -> Result<(String, i64, (i64, i64))> {
        let c = self.config;
        let (mut h, mut w) = (c.image_height, c.image_width);
        let down = |n: i64| (n + 1) / 2; // 3x3 (or 7x7 / pool) stride 2, padding 1 (3)
        match c.backbone {
            BackboneKind::SmallCnn => {
                let mut y = x.to_string();
                for (i, &channels) in c.cnn_channels.iter().enumerate() {
                    let p = format!("backbone.stage{i}");
                    (h, w) = (down(h), down(w));
                    let d = self.conv(&y, &format!("{p}.down"), 2, 1)?;
                    let d = self.group_norm(&d, &format!("{p}.norm_down"), channels, (h, w))?;
                    y = self.g.op("Relu", &[&d], &[]);
                    let r = self.conv(&y, &format!("{p}.res"), 1, 1)?;
                    let r = self.group_norm(&r, &format!("{p}.norm_res"), channels, (h, w))?;
                    let r = self.g.op("Relu", &[&r], &[]);
                    y = self.g.op("Add", &[&y, &r], &[]);
                }
                Ok((y, *c.cnn_channels.last().context("the small CNN has no stage")?, (h, w)))
            }
            BackboneKind::Resnet18 => {
                let y = self.conv(x, "backbone.conv1", 2, 3)?;
                let y = self.batch_norm(&y, "backbone.bn1")?;
                let y = self.g.op("Relu", &[&y], &[]);
                let mut y = self.g.op(
                    "MaxPool",
                    &[&y],
                    &[
                        Attr::Ints("kernel_shape", vec![3, 3]),
                        Attr::Ints("strides", vec![2, 2]),
                        Attr::Ints("pads", vec![1, 1, 1, 1]),
                    ],
                );
                let mut c_in = 64;
                for (layer, c_out) in [64i64, 128, 256, 512].into_iter().enumerate() {
                    for block in 0..2 {
                        let p = format!("backbone.layer{}.{block}", layer + 1);
                        let stride = if layer > 0 && block == 0 { 2 } else { 1 };
                        let a = self.conv(&y, &format!("{p}.conv1"), stride, 1)?;
                        let a = self.batch_norm(&a, &format!("{p}.bn1"))?;
                        let a = self.g.op("Relu", &[&a], &[]);
                        let a = self.conv(&a, &format!("{p}.conv2"), 1, 1)?;
                        let a = self.batch_norm(&a, &format!("{p}.bn2"))?;
                        let skip = if block == 0 && (stride != 1 || c_in != c_out) {
                            let s = self.conv(&y, &format!("{p}.downsample.0"), stride, 0)?;
                            self.batch_norm(&s, &format!("{p}.downsample.1"))?
                        } else {
                            y.clone()
                        };
                        let sum = self.g.op("Add", &[&skip, &a], &[]);
                        y = self.g.op("Relu", &[&sum], &[]);
                        c_in = c_out;
                    }
                }
                let (fh, fw) = c.feature_map_size();
                Ok((y, 512, (fh, fw)))
            }
        }
    }

    /// Multi-head attention of the layer `prefix`: query [B, Lq, d], key
    /// and value [B, Lk, d] -> [B, Lq, d].
    fn attention(&mut self, query: &str, key: &str, value: &str, prefix: &str, lq: i64, lk: i64) -> Result<String> {
        let (b, d, heads) = (self.batch, self.config.d_model, self.config.n_heads);
        let head_dim = d / heads;
        let q = self.linear(query, &format!("{prefix}.q"))?;
        let k = self.linear(key, &format!("{prefix}.k"))?;
        let v = self.linear(value, &format!("{prefix}.v"))?;
        let split_q = self.g.shape(&[b, lq, heads, head_dim]);
        let split_k = self.g.shape(&[b, lk, heads, head_dim]);
        let q = self.g.op("Reshape", &[&q, &split_q], &[]);
        let q = self.g.op("Transpose", &[&q], &[Attr::Ints("perm", vec![0, 2, 1, 3])]); // [B, H, Lq, dh]
        let k = self.g.op("Reshape", &[&k, &split_k], &[]);
        let k = self.g.op("Transpose", &[&k], &[Attr::Ints("perm", vec![0, 2, 3, 1])]); // [B, H, dh, Lk]
        let v = self.g.op("Reshape", &[&v, &split_k], &[]);
        let v = self.g.op("Transpose", &[&v], &[Attr::Ints("perm", vec![0, 2, 1, 3])]); // [B, H, Lk, dh]
        let scores = self.g.op("MatMul", &[&q, &k], &[]);
        let scale = self.g.constant("scale", &Tensor::from_slice(&[1.0 / (head_dim as f32).sqrt()]));
        let scores = self.g.op("Mul", &[&scores, &scale], &[]);
        let weights = self.g.op("Softmax", &[&scores], &[Attr::Int("axis", -1)]);
        let context = self.g.op("MatMul", &[&weights, &v], &[]); // [B, H, Lq, dh]
        let context = self.g.op("Transpose", &[&context], &[Attr::Ints("perm", vec![0, 2, 1, 3])]);
        let merged = self.g.shape(&[b, lq, d]);
        let context = self.g.op("Reshape", &[&context, &merged], &[]);
        self.linear(&context, &format!("{prefix}.out"))
    }

    /// Linear -> ReLU -> Linear of the layer `prefix`.
    fn feed_forward(&mut self, x: &str, prefix: &str) -> Result<String> {
        let h = self.linear(x, &format!("{prefix}.fc1"))?;
        let h = self.g.op("Relu", &[&h], &[]);
        self.linear(&h, &format!("{prefix}.fc2"))
    }
}

/// ACT's inference graph at batch `batch`, as ONNX model bytes.
///
/// # Errors
/// A variable the architecture needs is missing, or `batch` < 1.
pub fn export(policy: &ActPolicy, batch: i64) -> Result<Vec<u8>> {
    ensure!(batch >= 1, "the batch size must be at least 1, got {batch}");
    let config = policy.config();
    let vars: HashMap<String, Tensor> =
        policy.var_store().variables().into_iter().map(|(n, t)| (n, t.detach().to_kind(Kind::Float))).collect();
    let mut m = Builder { g: Graph::new(), vars, config, batch };
    let (h, w, d, k) = (config.image_height, config.image_width, config.d_model, config.chunk_size);

    // Images [B, H, W, 3] u8 -> normalised [B, 3, H, W] f32 (+ CoordConv channels).
    let x = m.g.op("Cast", &["images"], &[Attr::Int("to", ElemType::Float as i64)]);
    let x = m.g.op("Transpose", &[&x], &[Attr::Ints("perm", vec![0, 3, 1, 2])]);
    let scale = m.g.constant("u8_scale", &Tensor::from_slice(&[255.0f32]));
    let x = m.g.op("Div", &[&x, &scale], &[]);
    let mean = m.g.constant("image_mean", &Tensor::from_slice(&config.image_mean).view([1, 3, 1, 1]));
    let std = m.g.constant("image_std", &Tensor::from_slice(&config.image_std).view([1, 3, 1, 1]));
    let x = m.g.op("Sub", &[&x, &mean], &[]);
    let mut x = m.g.op("Div", &[&x, &std], &[]);
    if config.coord_channels {
        let opts = (Kind::Float, tch::Device::Cpu);
        let ys = Tensor::linspace(-1.0, 1.0, h, opts).view([1, 1, h, 1]).expand([batch, 1, h, w], true);
        let xs = Tensor::linspace(-1.0, 1.0, w, opts).view([1, 1, 1, w]).expand([batch, 1, h, w], true);
        let (xs, ys) = (m.g.constant("coord_x", &xs), m.g.constant("coord_y", &ys));
        x = m.g.op("Concat", &[&x, &xs, &ys], &[Attr::Int("axis", 1)]);
    }

    // Backbone and projection -> image tokens [B, N, d].
    let (features, _, (fh, fw)) = m.backbone(&x)?;
    let n = fh * fw;
    let projected = m.conv(&features, "input_proj", 1, 0)?;
    let flat = m.g.shape(&[batch, d, n]);
    let tokens = m.g.op("Reshape", &[&projected, &flat], &[]);
    let tokens = m.g.op("Transpose", &[&tokens], &[Attr::Ints("perm", vec![0, 2, 1])]);

    // Style token (z = 0: the projection's bias), joint-state token, images.
    let style_bias = m.var("latent_proj.bias")?.view([1, 1, d]).expand([batch, 1, d], true);
    let style = m.g.constant("style_token", &style_bias);
    let state = m.linear("qpos", "state_proj")?;
    let one_token = m.g.shape(&[batch, 1, d]);
    let state = m.g.op("Reshape", &[&state, &one_token], &[]);
    let mut x = m.g.op("Concat", &[&style, &state, &tokens], &[Attr::Int("axis", 1)]); // [B, 2 + N, d]
    let image_pos = sine_position_embedding_2d(fh, fw, d);
    let pos = Tensor::cat(&[m.var("token_pos")?.shallow_clone(), image_pos], 0);
    let pos = m.g.constant("pos", &pos); // [2 + N, d]
    let l = n + 2;

    for i in 0..config.n_encoder_layers {
        let p = format!("encoder.layer{i}");
        let qk = m.g.op("Add", &[&x, &pos], &[]);
        let attended = m.attention(&qk, &qk, &x, &format!("{p}.self_attn"), l, l)?;
        let y = m.add_norm(&x, &attended, &format!("{p}.norm1"))?;
        let ff = m.feed_forward(&y, &format!("{p}.ff"))?;
        x = m.add_norm(&y, &ff, &format!("{p}.norm2"))?;
    }
    let memory = x;

    let queries = m.weight("queries")?; // [K, d]
    let mut tgt = m.g.constant("tgt", &Tensor::zeros([batch, k, d], (Kind::Float, tch::Device::Cpu)));
    let keys = m.g.op("Add", &[&memory, &pos], &[]);
    for i in 0..config.n_decoder_layers {
        let p = format!("decoder.layer{i}");
        let q = m.g.op("Add", &[&tgt, &queries], &[]);
        let attended = m.attention(&q, &q, &tgt, &format!("{p}.self_attn"), k, k)?;
        let t = m.add_norm(&tgt, &attended, &format!("{p}.norm1"))?;
        let q = m.g.op("Add", &[&t, &queries], &[]);
        let crossed = m.attention(&q, &keys, &memory, &format!("{p}.cross_attn"), k, l)?;
        let t = m.add_norm(&t, &crossed, &format!("{p}.norm2"))?;
        let ff = m.feed_forward(&t, &format!("{p}.ff"))?;
        tgt = m.add_norm(&t, &ff, &format!("{p}.norm3"))?;
    }
    let normed = m.layer_norm(&tgt, "decoder.norm")?;
    let actions = m.linear(&normed, "action_head")?;

    let inputs = [
        value_info("qpos", ElemType::Float, &[batch, STATE_DIM]),
        value_info("images", ElemType::Uint8, &[batch, h, w, 3]),
    ];
    let outputs =
        [(actions.as_str(), "actions", vec![batch, k, ACTION_DIM]), (memory.as_str(), "memory", vec![batch, l, d])];
    Ok(m.g.finish(&inputs, &outputs))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::act::{Normalization, Preset};

    /// Reads one protobuf field (number, wire type, payload or varint) at `at`.
    fn field(bytes: &[u8], at: &mut usize) -> (u32, u8, Vec<u8>, u64) {
        let varint = |at: &mut usize| {
            let (mut v, mut shift) = (0u64, 0);
            loop {
                let b = bytes[*at];
                *at += 1;
                v |= u64::from(b & 0x7f) << shift;
                shift += 7;
                if b < 0x80 {
                    return v;
                }
            }
        };
        let key = varint(at);
        let (number, wire_type) = ((key >> 3) as u32, (key & 7) as u8);
        match wire_type {
            0 => (number, 0, Vec::new(), varint(at)),
            2 => {
                let len = varint(at) as usize;
                let payload = bytes[*at..*at + len].to_vec();
                *at += len;
                (number, 2, payload, 0)
            }
            5 => {
                *at += 4;
                (number, 5, bytes[*at - 4..*at].to_vec(), 0)
            }
            other => panic!("unexpected wire type {other}"),
        }
    }

    fn fields(bytes: &[u8]) -> Vec<(u32, u8, Vec<u8>, u64)> {
        let mut at = 0;
        let mut out = Vec::new();
        while at < bytes.len() {
            out.push(field(bytes, &mut at));
        }
        out
    }

    #[test]
    fn varints_encode_as_protobuf_does() {
        let enc = |v| {
            let mut b = Vec::new();
            wire::varint(&mut b, v);
            b
        };
        assert_eq!(enc(0), [0]);
        assert_eq!(enc(1), [1]);
        assert_eq!(enc(300), [0xac, 0x02]);
        assert_eq!(enc(u64::MAX).len(), 10);
    }

    #[test]
    fn the_export_is_a_model_with_the_graph_inputs_outputs_and_every_inference_weight() {
        let preset = Preset::load("smoke").unwrap();
        tch::manual_seed(0);
        let policy = ActPolicy::new(&preset.model, Normalization::identity(), tch::Device::Cpu).unwrap();
        let bytes = export(&policy, 2).unwrap();
        let model = fields(&bytes);
        assert!(model.iter().any(|f| f.0 == 1 && f.3 == IR_VERSION), "ir_version");
        let opset = model.iter().find(|f| f.0 == 8).expect("an opset import");
        assert!(fields(&opset.2).iter().any(|f| f.0 == 2 && f.3 == OPSET as u64));
        let graph = fields(&model.iter().find(|f| f.0 == 7).expect("a graph").2);
        let names = |number: u32| -> Vec<String> {
            graph
                .iter()
                .filter(|f| f.0 == number)
                .map(|f| {
                    let name = fields(&f.2).into_iter().find(|g| g.0 == 1).expect("a name").2;
                    String::from_utf8(name).unwrap()
                })
                .collect()
        };
        assert_eq!(names(11), ["qpos", "images"]);
        assert_eq!(names(12), ["actions", "memory"]);
        // Every weight the inference reads is an initializer (the CVAE
        // encoder's, training only, are not).
        let initializer_floats: usize = graph
            .iter()
            .filter(|f| f.0 == 5)
            .map(|f| fields(&f.2).into_iter().find(|g| g.0 == 9).map_or(0, |raw| raw.2.len()))
            .sum();
        let inference_weights: i64 = policy
            .var_store()
            .variables()
            .iter()
            .filter(|(name, _)| !name.starts_with("vae.") && name.as_str() != "latent_proj.weight")
            .map(|(_, t)| t.numel() as i64)
            .sum();
        assert!(initializer_floats as i64 >= 4 * inference_weights, "{initializer_floats} bytes of initializers");
        let ops: Vec<String> = graph
            .iter()
            .filter(|f| f.0 == 1)
            .map(|f| String::from_utf8(fields(&f.2).into_iter().find(|g| g.0 == 4).unwrap().2).unwrap())
            .collect();
        for op in ["Conv", "InstanceNormalization", "MatMul", "Softmax", "LayerNormalization"] {
            assert!(ops.iter().any(|o| o == op), "no {op} node");
        }
        assert!(export(&policy, 0).is_err(), "batch 0 is refused");
    }
}
