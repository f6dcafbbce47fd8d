//! AdamW (Adam for a weight decay of 0), written out so that its moments
//! can be checkpointed and restored exactly. Both trainers use it: ACT with
//! its own learning rate for the backbone, PPO with gradient clipping.

use std::path::Path;

use anyhow::{ensure, Context, Result};
use tch::{nn, Device, Tensor};

/// AdamW with decoupled weight decay (Loshchilov and Hutter), written out so
/// that its moments can be saved and restored. Variables whose name starts
/// with the optimiser's `backbone_prefix` use `lr_backbone`.
#[derive(Debug)]
pub struct AdamW {
    params: Vec<(String, Tensor)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// One block per variable for [`adamw_update`]'s intermediate values
    /// (not part of the optimiser's state).
    scratch: Vec<Tensor>,
    steps: i64,
    /// Learning rate of the non-backbone variables.
    pub lr: f64,
    /// Learning rate of the backbone variables.
    pub lr_backbone: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
    /// The denominator's epsilon ([`EPS`] unless set).
    pub eps: f64,
    /// Variables whose name starts with this use `lr_backbone`.
    backbone_prefix: Option<&'static str>,
}

/// One AdamW update of `p` with gradient `g`, in place: `lr` the learning
/// rate, `wd` the decoupled weight decay, `c1` and `c2` the bias corrections
/// `1 - beta^t`, `scratch` a block of `p`'s shape that nothing else reads
/// (the optimiser keeps one per variable). The formula
///
/// ```text
/// m = beta1 m + (1 - beta1) g
/// v = beta2 v + (1 - beta2) g^2
/// p = p (1 - lr wd) - lr (m / c1) / (sqrt(v / c2) + eps)
/// ```
///
/// is evaluated as `p (1 - lr wd) + m / s` with
/// `s = -(c1 / lr) (sqrt(v) / sqrt(c2) + eps)`, so that each line below is
/// one pass over the variable and nothing is allocated: 8 passes, against
/// 15 passes and 4 fresh blocks written out one operation at a time (and
/// PyTorch's single-tensor AdamW: 8 passes, 2 fresh blocks). The values
/// equal the formula's up to rounding (tested against it in f64).
#[allow(clippy::too_many_arguments)]
pub fn adamw_update(
    p: &mut Tensor,
    m: &mut Tensor,
    v: &mut Tensor,
    scratch: &mut Tensor,
    g: &Tensor,
    lr: f64,
    wd: f64,
    c1: f64,
    c2: f64,
) {
    adamw_update_eps(p, m, v, scratch, g, lr, wd, c1, c2, EPS);
}

/// [`adamw_update`] with the denominator's epsilon `eps`.
#[allow(clippy::too_many_arguments)]
pub fn adamw_update_eps(
    p: &mut Tensor,
    m: &mut Tensor,
    v: &mut Tensor,
    scratch: &mut Tensor,
    g: &Tensor,
    lr: f64,
    wd: f64,
    c1: f64,
    c2: f64,
    eps: f64,
) {
    let _ = m.lerp_(g, 1.0 - BETA1); // m + (1 - beta1) (g - m)
    let _ = g.mul_out(scratch, g); // g^2
    let _ = v.lerp_(scratch, 1.0 - BETA2);
    if lr == 0.0 {
        return; // p (1 - 0) - 0: unchanged (and s would divide by zero)
    }
    let _ = v.sqrt_out(scratch);
    *scratch *= -c1 / (lr * c2.sqrt());
    *scratch += -eps * c1 / lr; // s
    *p *= 1.0 - lr * wd;
    let _ = p.addcdiv_(m, scratch);
}

/// AdamW's first-moment decay.
pub const BETA1: f64 = 0.9;
/// AdamW's second-moment decay.
pub const BETA2: f64 = 0.999;
/// AdamW's denominator epsilon.
pub const EPS: f64 = 1e-8;

impl AdamW {
    /// An optimiser over the trainable variables of `vs`; variables whose
    /// name starts with `backbone_prefix` use `lr_backbone`.
    pub fn new(
        vs: &nn::VarStore,
        lr: f64,
        lr_backbone: f64,
        weight_decay: f64,
        backbone_prefix: Option<&'static str>,
    ) -> Self {
        let mut params: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let m = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let v = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let scratch = params.iter().map(|(_, p)| p.zeros_like()).collect();
        Self { params, m, v, scratch, steps: 0, lr, lr_backbone, weight_decay, eps: EPS, backbone_prefix }
    }

    /// Optimiser steps taken.
    pub fn steps(&self) -> i64 {
        self.steps
    }

    /// Backpropagates `loss` and applies one update. The gradients come
    /// straight from the autograd engine rather than being summed into each
    /// variable's zeroed `.grad` (like PyTorch's `zero_grad(set_to_none=True)`):
    /// no clearing pass and no extra add, and the same values, since the
    /// engine sums a variable's contributions before either path sees them.
    pub fn backward_step(&mut self, loss: &Tensor) {
        let vars: Vec<&Tensor> = self.params.iter().map(|(_, p)| p).collect();
        let grads = Tensor::run_backward(&[loss], &vars, false, false);
        self.apply(&grads);
    }

    /// [`AdamW::backward_step`] with the gradients first scaled so that
    /// their global L2 norm is at most `max_norm` (PyTorch's
    /// `clip_grad_norm_`: scale `max_norm / (norm + 1e-6)` when below 1).
    pub fn backward_step_clipped(&mut self, loss: &Tensor, max_norm: f64) {
        let vars: Vec<&Tensor> = self.params.iter().map(|(_, p)| p).collect();
        let mut grads = Tensor::run_backward(&[loss], &vars, false, false);
        tch::no_grad(|| {
            let squares: Vec<Tensor> =
                grads.iter().filter(|g| g.defined()).map(|g| g.square().sum(tch::Kind::Float)).collect();
            if squares.is_empty() {
                return;
            }
            let norm = Tensor::stack(&squares, 0).sum(tch::Kind::Float).sqrt().double_value(&[]);
            let scale = max_norm / (norm + 1e-6);
            if scale < 1.0 {
                for g in grads.iter_mut().filter(|g| g.defined()) {
                    *g = &*g * scale;
                }
            }
        });
        self.apply(&grads);
    }

    /// One update with the gradients `grads` (one per variable, in order).
    fn apply(&mut self, grads: &[Tensor]) {
        self.steps += 1;
        let t = self.steps as i32;
        let (c1, c2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        tch::no_grad(|| {
            for (i, ((name, p), g)) in self.params.iter_mut().zip(grads).enumerate() {
                if !g.defined() {
                    continue; // not used by this loss
                }
                let backbone = self.backbone_prefix.is_some_and(|prefix| name.starts_with(prefix));
                let lr = if backbone { self.lr_backbone } else { self.lr };
                let (m, v, s) = (&mut self.m[i], &mut self.v[i], &mut self.scratch[i]);
                adamw_update_eps(p, m, v, s, g, lr, self.weight_decay, c1, c2, self.eps);
            }
        });
    }

    /// Writes the moments to a safetensors file (`m.<var>`, `v.<var>`).
    ///
    /// # Errors
    /// Fails when the file cannot be written.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut tensors = Vec::new();
        for (i, (name, _)) in self.params.iter().enumerate() {
            tensors.push((format!("m.{name}"), self.m[i].to_device(Device::Cpu)));
            tensors.push((format!("v.{name}"), self.v[i].to_device(Device::Cpu)));
        }
        tensors.push(("steps".to_string(), Tensor::from_slice(&[self.steps])));
        Tensor::write_safetensors(&tensors, path).with_context(|| format!("cannot write {}", path.display()))
    }

    /// Restores the moments written by [`AdamW::save`].
    ///
    /// # Errors
    /// Fails, naming the tensor, when one is missing or of another shape.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let mut map: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(path)
            .map_err(|e| anyhow::anyhow!("{}: cannot read optimiser state: {e}", path.display()))?
            .into_iter()
            .collect();
        for (i, (name, p)) in self.params.iter().enumerate() {
            for (prefix, slot) in [("m", &mut self.m[i]), ("v", &mut self.v[i])] {
                let key = format!("{prefix}.{name}");
                let t = map
                    .remove(&key)
                    .with_context(|| format!("{}: optimiser tensor {key} is missing", path.display()))?;
                ensure!(
                    t.size() == p.size(),
                    "{}: optimiser tensor {key} has shape {:?}, expected {:?}",
                    path.display(),
                    t.size(),
                    p.size()
                );
                *slot = t.to_device(p.device());
            }
        }
        let steps =
            map.remove("steps").with_context(|| format!("{}: optimiser tensor steps is missing", path.display()))?;
        self.steps = steps.int64_value(&[0]);
        Ok(())
    }
}
