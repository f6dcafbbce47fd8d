//! Which library runs ACT's linear layers and convolutions at inference:
//! a choice each [`super::ActPolicy`] carries ([`ActKernels`]), behind one
//! trait ([`LayerKernels`]) with an implementation per library.
//!
//! ATen sends a linear layer to MKL's GEMM. Portable numerics pin MKL to its
//! `COMPATIBLE` branch, the only one that gives the same bits on Intel and
//! AMD, and that branch runs at about a third of the core's speed: 27
//! GFLOP/s here against 56 to 76 for oneDNN's inner product
//! (`examples/act_kernels.rs`). ATen also keeps some convolutions on its
//! own im2col path (the cpu preset's 8x10 stage at batch 1: 3.9 ms, against
//! 1.25 ms on oneDNN). [`Onednn`] sends every inference-time linear layer
//! and convolution to oneDNN, whose ISA portable mode caps at AVX2: ACT's
//! inference (cpu preset, one thread) takes 23.6 ms instead of 39.7 at
//! batch 1 (results/bench/act_runtimes.json).
//!
//! [`ActKernels::Openvino`] runs the whole inference graph on OpenVINO
//! instead (about twice ATen's speed; [`super::openvino`]); its layers here
//! are ATen's, for training and for the check each compiled graph passes.
//!
//! The choice applies to inference only (no autograd through oneDNN's
//! layout): a forward pass says which it is with [`Pass`], and training
//! keeps ATen's own layers. Nothing is process-wide: a policy runs
//! [`ActKernels::DEFAULT`] unless told otherwise, and the numerics
//! fingerprint records the kernels of the policy it describes.

use serde::{Deserialize, Serialize};
use tch::{nn, Tensor};

/// The library behind ACT's inference-time linear layers and convolutions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ActKernels {
    /// ATen's own dispatch: MKL's GEMM for linear layers, oneDNN or im2col
    /// for convolutions (the numerics of every result recorded before the
    /// choice existed; results/history/aten/).
    Aten,
    /// oneDNN for every linear layer (inner product) and convolution: the
    /// default, and the numerics of the committed result tables.
    #[default]
    Onednn,
    /// The whole inference graph on OpenVINO's CPU plugin, in f32 (see
    /// `act::openvino`); libtorch's own layers (ATen's kernels) remain for
    /// training and for the check each compiled graph passes.
    Openvino,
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

    /// The layer kernels of this choice.
    pub fn layers(self) -> &'static dyn LayerKernels {
        match self {
            ActKernels::Aten => &Aten,
            ActKernels::Onednn => &Onednn,
            ActKernels::Openvino => &Openvino,
        }
    }
}

impl std::fmt::Display for ActKernels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A 2-D convolution's geometry: stride, padding and dilation per axis,
/// and the number of groups.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Step between windows.
    pub stride: [i64; 2],
    /// Zeros added on each side.
    pub padding: [i64; 2],
    /// Spacing of a kernel's taps.
    pub dilation: [i64; 2],
    /// Input channel groups.
    pub groups: i64,
}

impl ConvGeometry {
    /// A square kernel's stride and padding, no dilation, one group.
    pub fn square(stride: i64, padding: i64) -> Self {
        Self { stride: [stride, stride], padding: [padding, padding], dilation: [1, 1], groups: 1 }
    }
}

/// The inference-time kernels of ACT's layers. Inference only: an
/// implementation may carry no gradient.
pub trait LayerKernels: Sync {
    /// `x @ weight^T + bias`: x [.., in], weight [out, in], bias [out] -> [.., out].
    fn linear(&self, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Tensor;

    /// x [B, C_in, H, W], weight [C_out, C_in / groups, kh, kw] -> [B, C_out, H', W'].
    fn conv2d(&self, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, geometry: ConvGeometry) -> Tensor;
}

/// ATen's own kernels.
#[derive(Debug, Clone, Copy)]
pub struct Aten;

impl LayerKernels for Aten {
    fn linear(&self, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Tensor {
        x.linear(weight, bias)
    }

    fn conv2d(&self, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, g: ConvGeometry) -> Tensor {
        x.conv2d(weight, bias, g.stride, g.padding, g.dilation, g.groups)
    }
}

/// oneDNN's inner product and convolution.
#[derive(Debug, Clone, Copy)]
pub struct Onednn;

impl LayerKernels for Onednn {
    fn linear(&self, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Tensor {
        let mut size = x.size();
        let (inputs, outputs) = (weight.size()[1], weight.size()[0]);
        // oneDNN takes a 2-D, dense input in its own tensor type.
        let rows = x.reshape([-1, inputs]).contiguous(); // [rows, in]
        let y = rows.to_mkldnn().mkldnn_linear(weight, bias).to_dense(None, false); // [rows, out]
        *size.last_mut().expect("a linear layer's input has a feature dimension") = outputs;
        y.view(size.as_slice())
    }

    fn conv2d(&self, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, g: ConvGeometry) -> Tensor {
        x.contiguous().mkldnn_convolution(weight, bias, g.padding, g.stride, g.dilation, g.groups)
    }
}

/// OpenVINO runs the whole graph itself (`act::openvino`); libtorch's own
/// layers, under it, are ATen's.
#[derive(Debug, Clone, Copy)]
pub struct Openvino;

impl LayerKernels for Openvino {
    fn linear(&self, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Tensor {
        Aten.linear(x, weight, bias)
    }

    fn conv2d(&self, x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, g: ConvGeometry) -> Tensor {
        Aten.conv2d(x, weight, bias, g)
    }
}

/// What a forward pass is for: training (ATen's layers, with gradients and
/// dropout) or evaluation on a policy's kernels (no gradient, no dropout).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pass {
    /// Gradients, dropout, batch statistics where the model uses them.
    Train,
    /// Inference or a validation loss, on these kernels.
    Eval(ActKernels),
}

impl Pass {
    /// Whether this is a training pass (dropout on).
    pub fn is_train(self) -> bool {
        self == Pass::Train
    }

    /// `layer` applied to x [.., in] -> [.., out].
    pub fn linear(self, x: &Tensor, layer: &nn::Linear) -> Tensor {
        match self {
            Pass::Train => x.apply(layer),
            Pass::Eval(kernels) => kernels.layers().linear(x, &layer.ws, layer.bs.as_ref()),
        }
    }

    /// A convolution with `layer`'s weights and `geometry`.
    pub fn conv2d(self, x: &Tensor, layer: &nn::Conv2D, geometry: ConvGeometry) -> Tensor {
        match self {
            Pass::Train => x.apply(layer),
            Pass::Eval(kernels) => kernels.layers().conv2d(x, &layer.ws, layer.bs.as_ref(), geometry),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// oneDNN's layers compute what ATen's do (to rounding), on shapes with
    /// leading batch dimensions; OpenVINO's layers are ATen's, bit for bit.
    #[test]
    fn every_implementation_computes_the_same_layer() {
        tch::manual_seed(3);
        let x = Tensor::randn([2, 5, 7], (tch::Kind::Float, tch::Device::Cpu));
        let (w, b) = (Tensor::randn([4, 7], tch::kind::FLOAT_CPU), Tensor::randn([4], tch::kind::FLOAT_CPU));
        let aten = ActKernels::Aten.layers().linear(&x, &w, Some(&b));
        assert_eq!(aten.size(), [2, 5, 4]);
        let onednn = ActKernels::Onednn.layers().linear(&x, &w, Some(&b));
        assert!(aten.allclose(&onednn, 1e-5, 1e-5, false));
        assert!(aten.equal(&ActKernels::Openvino.layers().linear(&x, &w, Some(&b))));
        let image = Tensor::randn([1, 3, 8, 10], tch::kind::FLOAT_CPU);
        let kernel = Tensor::randn([6, 3, 3, 3], tch::kind::FLOAT_CPU);
        let g = ConvGeometry::square(2, 1);
        let aten = ActKernels::Aten.layers().conv2d(&image, &kernel, None, g);
        let onednn = ActKernels::Onednn.layers().conv2d(&image, &kernel, None, g);
        assert_eq!(aten.size(), [1, 6, 4, 5]);
        assert!(aten.allclose(&onednn, 1e-4, 1e-4, false));
        assert_eq!(ActKernels::default(), ActKernels::DEFAULT);
    }
}
