//! Which library runs ACT's linear layers and convolutions at inference.
//!
//! ATen sends a linear layer to MKL's GEMM. Portable numerics pin MKL to its
//! `COMPATIBLE` branch, the only one that gives the same bits on Intel and
//! AMD, and that branch runs at about a third of the core's speed: 27
//! GFLOP/s here against 56 to 76 for oneDNN's inner product
//! (`examples/act_kernels.rs`). ATen also keeps some convolutions on its
//! own im2col path (the cpu preset's 8x10 stage at batch 1: 3.9 ms, against
//! 1.25 ms on oneDNN). [`ActKernels::Onednn`] sends every inference-time
//! linear layer and convolution to oneDNN, whose ISA portable mode caps at
//! AVX2: ACT's inference (cpu preset, one thread) takes 23.6 ms instead of
//! 39.7 at batch 1 (results/bench/act_runtimes.json).
//!
//! [`ActKernels::Openvino`] runs the whole inference graph on OpenVINO
//! instead (about twice ATen's speed; [`crate::act::openvino`]); the layers here then stay on
//! ATen's kernels, for training and for its load-time check.
//!
//! The choice is process-wide, like the dispatch variables: [`super::apply`]
//! sets it before any tensor work, and the [`super::Fingerprint`] records
//! it. It applies to inference only (no autograd through oneDNN's layout);
//! training keeps ATen's path.

use std::sync::atomic::{AtomicU8, Ordering};

use serde::{Deserialize, Serialize};
use tch::{nn, Tensor};

/// The library behind ACT's inference-time linear layers and convolutions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ActKernels {
    /// ATen's own dispatch: MKL's GEMM for linear layers, oneDNN or im2col
    /// for convolutions (the numerics of every result recorded before the
    /// choice existed; results/history/aten/).
    Aten = 0,
    /// oneDNN for every linear layer (inner product) and convolution: the
    /// default, and the numerics of the committed result tables.
    #[default]
    Onednn = 1,
    /// The whole inference graph on OpenVINO's CPU plugin, in f32 (see
    /// `act::openvino`); libtorch's own layers (ATen's kernels) remain for
    /// training and for the check each compiled graph passes.
    Openvino = 2,
}

impl ActKernels {
    /// The default, as a constant (the `Default` derive is not const).
    pub const DEFAULT: ActKernels = ActKernels::Onednn;

    /// The name the command line and the fingerprint use.
    pub fn name(self) -> &'static str {
        match self {
            ActKernels::Aten => "aten",
            ActKernels::Onednn => "onednn",
            ActKernels::Openvino => "openvino",
        }
    }
}

impl std::fmt::Display for ActKernels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// This process's kernels: the default ([`ActKernels::Onednn`]) until
/// [`super::apply`] says otherwise, so that every entry point (the CLI, the
/// examples, a test, a library user) runs the default unless told.
static ACT_KERNELS: AtomicU8 = AtomicU8::new(ActKernels::DEFAULT as u8);

/// Sets this process's kernels (see [`super::apply`]).
pub fn set_act_kernels(kernels: ActKernels) {
    ACT_KERNELS.store(kernels as u8, Ordering::Relaxed);
}

/// This process's kernels.
pub fn act_kernels() -> ActKernels {
    match ACT_KERNELS.load(Ordering::Relaxed) {
        0 => ActKernels::Aten,
        1 => ActKernels::Onednn,
        _ => ActKernels::Openvino,
    }
}

/// `x @ weight^T + bias` on this process's [`act_kernels`]: x [.., in],
/// weight [out, in], bias [out] -> [.., out]. Inference only: the oneDNN
/// path carries no gradient.
pub fn linear(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Tensor {
    match act_kernels() {
        ActKernels::Aten | ActKernels::Openvino => x.linear(weight, bias),
        ActKernels::Onednn => {
            let mut size = x.size();
            let (inputs, outputs) = (weight.size()[1], weight.size()[0]);
            // oneDNN takes a 2-D, dense input in its own tensor type.
            let rows = x.reshape([-1, inputs]).contiguous(); // [rows, in]
            let y = rows.to_mkldnn().mkldnn_linear(weight, bias).to_dense(None, false); // [rows, out]
            *size.last_mut().expect("a linear layer's input has a feature dimension") = outputs;
            y.view(size.as_slice())
        }
    }
}

/// A 2-D convolution on this process's [`act_kernels`]: x [B, C_in, H, W],
/// weight [C_out, C_in / groups, kh, kw] -> [B, C_out, H', W']. Inference
/// only, as [`linear`].
pub fn conv2d(
    x: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
    stride: [i64; 2],
    padding: [i64; 2],
    dilation: [i64; 2],
    groups: i64,
) -> Tensor {
    match act_kernels() {
        ActKernels::Aten | ActKernels::Openvino => x.conv2d(weight, bias, stride, padding, dilation, groups),
        ActKernels::Onednn => x.contiguous().mkldnn_convolution(weight, bias, padding, stride, dilation, groups),
    }
}

/// [`linear`] through `layer` outside training; ATen's own `layer` (with
/// its gradient) when `train`.
pub fn apply_linear(x: &Tensor, layer: &nn::Linear, train: bool) -> Tensor {
    if train {
        x.apply(layer)
    } else {
        linear(x, &layer.ws, layer.bs.as_ref())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_process_that_never_chose_runs_the_default_kernels() {
        assert_eq!(ActKernels::DEFAULT, ActKernels::default());
        for k in [ActKernels::Aten, ActKernels::Onednn, ActKernels::Openvino] {
            assert_eq!(
                match k as u8 {
                    0 => ActKernels::Aten,
                    1 => ActKernels::Onednn,
                    _ => ActKernels::Openvino,
                },
                k
            );
        }
        // No test of this binary calls `set_act_kernels`.
        assert_eq!(act_kernels(), ActKernels::default());
    }
}
