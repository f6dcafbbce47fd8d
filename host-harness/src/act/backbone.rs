//! ACT's image backbones: ResNet18 (torchvision's names, optional frozen
//! batch norm) and the small CNN, [B, 3, H, W] -> [B, C, h, w].

use tch::nn;
use tch::Tensor;

use super::config::{ActConfig, BackboneKind};
use super::kernels::{ConvGeometry, Pass};

/// A square-kernel 2-D convolution whose evaluation runs on the pass's
/// kernels (tch's `nn::Conv2D` keeps its stride and padding private).
#[derive(Debug)]
pub(super) struct Conv2d {
    layer: nn::Conv2D,
    stride: i64,
    padding: i64,
}

impl Conv2d {
    /// `c_in` -> `c_out` channels, a `k` x `k` kernel, with or without bias.
    pub(super) fn new(p: nn::Path, c_in: i64, c_out: i64, k: i64, stride: i64, padding: i64, bias: bool) -> Self {
        let layer = nn::conv2d(p, c_in, c_out, k, nn::ConvConfig { stride, padding, bias, ..Default::default() });
        Self { layer, stride, padding }
    }

    /// [B, C_in, H, W] -> [B, C_out, H', W'].
    pub(super) fn forward(&self, x: &Tensor, pass: Pass) -> Tensor {
        pass.conv2d(x, &self.layer, ConvGeometry::square(self.stride, self.padding))
    }
}

/// A ResNet basic block (two 3x3 convolutions with batch norm, identity or
/// 1x1 projection shortcut).
#[derive(Debug)]
pub(super) struct BasicBlock {
    conv1: Conv2d,
    bn1: nn::BatchNorm,
    conv2: Conv2d,
    bn2: nn::BatchNorm,
    shortcut: Option<(Conv2d, nn::BatchNorm)>,
}

/// A batch norm; with `frozen` its affine terms take no gradient (the
/// forward pass then also keeps it in evaluation mode, see
/// [`ActConfig::frozen_batch_norm`]).
fn batch_norm(p: nn::Path, channels: i64, frozen: bool) -> nn::BatchNorm {
    let bn = nn::batch_norm2d(p, channels, Default::default());
    if frozen {
        for t in bn.ws.iter().chain(bn.bs.iter()) {
            let _ = t.set_requires_grad(false);
        }
    }
    bn
}

fn conv_no_bias(p: nn::Path, c_in: i64, c_out: i64, k: i64, stride: i64, padding: i64) -> Conv2d {
    Conv2d::new(p, c_in, c_out, k, stride, padding, false)
}

impl BasicBlock {
    pub(super) fn new(p: nn::Path, c_in: i64, c_out: i64, stride: i64, frozen: bool) -> Self {
        let shortcut = (stride != 1 || c_in != c_out).then(|| {
            (
                conv_no_bias(&p / "downsample" / "0", c_in, c_out, 1, stride, 0),
                batch_norm(&p / "downsample" / "1", c_out, frozen),
            )
        });
        Self {
            conv1: conv_no_bias(&p / "conv1", c_in, c_out, 3, stride, 1),
            bn1: batch_norm(&p / "bn1", c_out, frozen),
            conv2: conv_no_bias(&p / "conv2", c_out, c_out, 3, 1, 1),
            bn2: batch_norm(&p / "bn2", c_out, frozen),
            shortcut,
        }
    }

    /// [B, C_in, h, w] -> [B, C_out, h / stride, w / stride]; batch norm
    /// from the batch's statistics when `batch_stats`, gradients when training.
    pub(super) fn forward(&self, x: &Tensor, batch_stats: bool, pass: Pass) -> Tensor {
        let conv = |x: &Tensor, layer: &Conv2d| layer.forward(x, pass);
        let y = conv(&conv(x, &self.conv1).apply_t(&self.bn1, batch_stats).relu(), &self.conv2)
            .apply_t(&self.bn2, batch_stats);
        let skip = match &self.shortcut {
            Some((layer, bn)) => conv(x, layer).apply_t(bn, batch_stats),
            None => x.shallow_clone(),
        };
        (skip + y).relu()
    }
}

/// Groups of the small CNN's group norms over `channels` channels.
pub(super) fn group_norm_groups(channels: i64) -> i64 {
    if channels % 8 == 0 {
        8
    } else {
        1
    }
}

/// The image backbone: [B, 3, H, W] normalised images -> [B, C, h, w].
#[derive(Debug)]
pub(super) enum Backbone {
    /// ResNet18 up to layer4 (torchvision's variable names).
    Resnet18 { conv1: Conv2d, bn1: nn::BatchNorm, blocks: Vec<BasicBlock> },
    /// Per stage: stride-2 conv + group norm + ReLU, then x + ReLU(GN(conv(x))).
    SmallCnn { stages: Vec<(Conv2d, nn::GroupNorm, Conv2d, nn::GroupNorm)> },
}

impl Backbone {
    pub(super) fn new(p: nn::Path, c: &ActConfig) -> Self {
        match c.backbone {
            BackboneKind::Resnet18 => {
                let mut blocks = Vec::new();
                let mut c_in = 64;
                for (layer, c_out) in [64, 128, 256, 512].into_iter().enumerate() {
                    let stride = if layer == 0 { 1 } else { 2 };
                    let lp = &p / format!("layer{}", layer + 1);
                    blocks.push(BasicBlock::new(&lp / "0", c_in, c_out, stride, c.frozen_batch_norm));
                    blocks.push(BasicBlock::new(&lp / "1", c_out, c_out, 1, c.frozen_batch_norm));
                    c_in = c_out;
                }
                Backbone::Resnet18 {
                    conv1: conv_no_bias(&p / "conv1", c.input_channels(), 64, 7, 2, 3),
                    bn1: batch_norm(&p / "bn1", 64, c.frozen_batch_norm),
                    blocks,
                }
            }
            BackboneKind::SmallCnn => {
                let mut stages = Vec::new();
                let mut c_in = c.input_channels();
                for (i, &c_out) in c.cnn_channels.iter().enumerate() {
                    let sp = &p / format!("stage{i}");
                    let groups = group_norm_groups(c_out);
                    let conv =
                        |name: &str, ci: i64, stride: i64| Conv2d::new(&sp / name, ci, c_out, 3, stride, 1, true);
                    stages.push((
                        conv("down", c_in, 2),
                        nn::group_norm(&sp / "norm_down", groups, c_out, Default::default()),
                        conv("res", c_out, 1),
                        nn::group_norm(&sp / "norm_res", groups, c_out, Default::default()),
                    ));
                    c_in = c_out;
                }
                Backbone::SmallCnn { stages }
            }
        }
    }

    /// [B, 3, H, W] -> [B, C, h, w]; batch norm from the batch's statistics
    /// when `batch_stats`, gradients when training (evaluation runs on the
    /// pass's kernels).
    pub(super) fn forward(&self, x: &Tensor, batch_stats: bool, pass: Pass) -> Tensor {
        let conv = |x: &Tensor, layer: &Conv2d| layer.forward(x, pass);
        match self {
            Backbone::Resnet18 { conv1, bn1, blocks } => {
                let mut y =
                    conv(x, conv1).apply_t(bn1, batch_stats).relu().max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
                for block in blocks {
                    y = block.forward(&y, batch_stats, pass);
                }
                y
            }
            Backbone::SmallCnn { stages } => {
                let mut y = x.shallow_clone();
                for (down, norm_down, res, norm_res) in stages {
                    y = conv(&y, down).apply(norm_down).relu();
                    y = &y + conv(&y, res).apply(norm_res).relu();
                }
                y
            }
        }
    }
}
