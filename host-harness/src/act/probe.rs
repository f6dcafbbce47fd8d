//! The numerics probe: a small network with ACT's kinds of layers
//! (3x3 and 1x1 convolutions, batch norm, ReLU, linear layers, attention's
//! matmuls and softmax, layer norm) on fixed weights and a fixed input.
//! The hash of its output bits says whether two processes compute ACT's
//! operations to the same bits: it is part of every numerics fingerprint.

use tch::{Kind, Tensor};

use super::kernels::{ActKernels, ConvGeometry};
use crate::numerics::fnv1a;

/// Deterministic values in [-scale/2, scale/2) from a multiplicative hash,
/// computed in Rust (no random generator, no libtorch kernel).
fn values(n: usize, salt: u32, scale: f32) -> Vec<f32> {
    (0..n)
        .map(|i| {
            let h = (i as u32).wrapping_add(salt.wrapping_mul(0x9e37_79b9)).wrapping_mul(2_654_435_761);
            ((h >> 8) as f32 / (1u32 << 24) as f32 - 0.5) * scale
        })
        .collect()
}

/// A tensor of `shape` filled by [`values`], scaled for a fan-in of `fan_in`.
fn fixed(shape: &[i64], salt: u32, fan_in: i64) -> Tensor {
    let n = shape.iter().product::<i64>() as usize;
    let scale = 2.0 / (fan_in as f32).sqrt();
    Tensor::from_slice(&values(n, salt, scale)).reshape(shape)
}

/// FNV-1a over the f32 bits of `t`, in row-major order.
fn tensor_hash(t: &Tensor) -> u64 {
    let flat = Vec::<f32>::try_from(t.to_kind(Kind::Float).contiguous().view(-1))
        .expect("a contiguous f32 tensor converts to a Vec<f32>");
    fnv1a(flat.iter().flat_map(|x| x.to_bits().to_le_bytes()))
}

/// Runs the probe on `kernels` at batch 1 and batch 3 and returns the hash
/// of both outputs, in hex (16 digits).
pub fn probe_hash(kernels: ActKernels) -> String {
    tch::no_grad(|| {
        let mut h = 0u64;
        for batch in [1i64, 3] {
            let out = forward(&fixed(&[batch, 3, 48, 64], 1, 1), kernels);
            h = h.rotate_left(7) ^ tensor_hash(&out);
        }
        format!("{h:016x}")
    })
}

/// The probe network: image [B, 3, 48, 64] -> tokens [B, 48, 64].
fn forward(image: &Tensor, kernels: ActKernels) -> Tensor {
    let layers = kernels.layers();
    let d = 64i64;
    // Backbone: 3x3 stride 2, batch norm (inference), ReLU, 3x3 stride 2, a
    // 3x3 stride 2 with 64 channels, then a 1x1 projection, as ACT's input_proj.
    let conv = |x: &Tensor, w: &Tensor, b: Option<&Tensor>, stride: i64, pad: i64| {
        layers.conv2d(x, w, b, ConvGeometry::square(stride, pad))
    };
    let mut x = conv(image, &fixed(&[16, 3, 3, 3], 2, 27), None, 2, 1);
    x = x.batch_norm(
        Some(fixed(&[16], 3, 1) + 1.0),
        Some(fixed(&[16], 4, 1)),
        Some(fixed(&[16], 5, 1)),
        Some(fixed(&[16], 6, 1).abs() + 0.5),
        false,
        0.1,
        1e-5,
        false,
    );
    x = x.relu();
    x = conv(&x, &fixed(&[32, 16, 3, 3], 7, 144), Some(&fixed(&[32], 8, 1)), 2, 1).relu();
    x = conv(&x, &fixed(&[d, 32, 3, 3], 9, 288), None, 2, 1).relu();
    x = conv(&x, &fixed(&[d, d, 1, 1], 10, d), Some(&fixed(&[d], 11, 1)), 1, 0);
    let (b, c) = (x.size()[0], x.size()[1]);
    let tokens = x.view([b, c, -1]).permute([0, 2, 1]); // [B, L, d]
                                                        // One attention block with a feed-forward layer, post-norm as ACT's.
    let heads = 4i64;
    let linear = |t: &Tensor, salt: u32, i: i64, o: i64| {
        layers.linear(t, &fixed(&[o, i], salt, i), Some(&fixed(&[o], salt + 1, 1)))
    };
    let split = |t: Tensor| t.view([b, -1, heads, d / heads]).transpose(1, 2); // [B, H, L, d/H]
    let (q, k, v) =
        (split(linear(&tokens, 20, d, d)), split(linear(&tokens, 22, d, d)), split(linear(&tokens, 24, d, d)));
    let scores = q.matmul(&k.transpose(-2, -1)) * (1.0 / ((d / heads) as f64).sqrt());
    let context = scores.softmax(-1, Kind::Float).matmul(&v).transpose(1, 2).contiguous().view([b, -1, d]);
    let attended = (&tokens + linear(&context, 26, d, d)).layer_norm([d], None::<Tensor>, None::<Tensor>, 1e-5, false);
    let hidden = linear(&attended, 28, d, 4 * d).relu();
    (&attended + linear(&hidden, 30, 4 * d, d)).layer_norm([d], None::<Tensor>, None::<Tensor>, 1e-5, false)
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_probe_is_a_pure_function_of_the_numerics() {
        use super::{probe_hash, ActKernels};
        assert_eq!(probe_hash(ActKernels::Onednn), probe_hash(ActKernels::Onednn));
        assert_eq!(probe_hash(ActKernels::Onednn).len(), 16);
        // The hash sees the kernels: ATen's GEMM rounds otherwise.
        assert_ne!(probe_hash(ActKernels::Aten), probe_hash(ActKernels::Onednn));
    }
}
