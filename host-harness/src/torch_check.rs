//! A tiny libtorch workout: fit a small MLP to `y = sin(x)` with Adam and
//! round-trip its weights through a `.safetensors` file. Used by the `smoke`
//! CLI command to show that libtorch links, trains and serialises.

use std::path::Path;

use anyhow::{ensure, Context, Result};
use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, Tensor};

/// Hidden width of [`sine_mlp`].
pub const HIDDEN: i64 = 32;

/// A 1 -> [`HIDDEN`] -> [`HIDDEN`] -> 1 MLP with tanh activations, its
/// variables created under `path` (so two stores built the same way have the
/// same variable names).
pub fn sine_mlp(path: &nn::Path) -> nn::Sequential {
    nn::seq()
        .add(nn::linear(path / "fc1", 1, HIDDEN, Default::default()))
        .add_fn(|x| x.tanh())
        .add(nn::linear(path / "fc2", HIDDEN, HIDDEN, Default::default()))
        .add_fn(|x| x.tanh())
        .add(nn::linear(path / "out", HIDDEN, 1, Default::default()))
}

/// `n` inputs drawn uniformly from `[-pi, pi]` (shape `[n, 1]`) and their
/// sines, from torch's global generator (seed it with [`tch::manual_seed`]).
pub fn sine_batch(n: i64) -> (Tensor, Tensor) {
    let x = (Tensor::rand([n, 1], (Kind::Float, Device::Cpu)) * 2.0 - 1.0) * std::f64::consts::PI;
    let y = x.sin();
    (x, y)
}

/// Mean squared error of `net` on `(x, y)`.
pub fn mse(net: &impl Module, x: &Tensor, y: &Tensor) -> Tensor {
    net.forward(x).mse_loss(y, tch::Reduction::Mean)
}

/// Losses before and after [`fit`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitReport {
    /// Loss with the initial weights.
    pub initial_loss: f64,
    /// Loss after the last Adam step.
    pub final_loss: f64,
}

/// Trains `net` (whose variables live in `vs`) on `(x, y)` for `steps` full
/// batch Adam steps at learning rate `lr`.
///
/// # Errors
/// Fails when the optimiser cannot be built or a loss is not finite.
pub fn fit(vs: &nn::VarStore, net: &impl Module, x: &Tensor, y: &Tensor, steps: usize, lr: f64) -> Result<FitReport> {
    let mut opt = nn::Adam::default().build(vs, lr).context("building Adam")?;
    let initial_loss = tch::no_grad(|| mse(net, x, y)).double_value(&[]);
    for _ in 0..steps {
        opt.backward_step(&mse(net, x, y));
    }
    let final_loss = tch::no_grad(|| mse(net, x, y)).double_value(&[]);
    ensure!(initial_loss.is_finite() && final_loss.is_finite(), "non-finite loss");
    Ok(FitReport { initial_loss, final_loss })
}

/// Saves `vs` to `file` (must end in `.safetensors`), loads it into a fresh
/// store holding a new [`sine_mlp`], and reports whether the two networks give
/// bitwise identical outputs on `x`.
///
/// # Errors
/// Fails when saving or loading fails.
pub fn safetensors_roundtrip(vs: &nn::VarStore, net: &impl Module, file: &Path, x: &Tensor) -> Result<bool> {
    vs.save(file).with_context(|| format!("saving {}", file.display()))?;
    let mut fresh = nn::VarStore::new(Device::Cpu);
    let fresh_net = sine_mlp(&fresh.root());
    fresh.load(file).with_context(|| format!("loading {}", file.display()))?;
    let (a, b) = tch::no_grad(|| (net.forward(x), fresh_net.forward(x)));
    Ok(a.equal(&b))
}
