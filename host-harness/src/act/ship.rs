//! `ship-act`: a trained checkpoint copied for shipping, with f16 weights,
//! and checked: the file size, and that the f16 copy acts like the original.

use std::path::Path;

use anyhow::{ensure, Result};

use super::policy::{ActPolicy, WeightStorage, WEIGHTS_FILE};

/// Largest change of an action the f16 copy may make (rad).
pub const MAX_F16_ACTION_CHANGE: f64 = 1e-2;

/// What a shipped copy measured.
#[derive(Debug, Clone, Copy)]
pub struct ShipReport {
    /// Size of the weights file (MB, 10^6 bytes).
    pub megabytes: f64,
    /// Largest action change from f16 on the probe observation (rad).
    pub worst_action_change: f64,
    /// Training step of the checkpoint.
    pub step: usize,
    /// Its validation loss.
    pub val_loss: Option<f64>,
}

/// Saves `act` to `out` with f16 weights (config, data seeds and validation
/// loss kept), then checks the file size against `max_mb` and that the
/// reloaded f16 policy's chunk stays within [`MAX_F16_ACTION_CHANGE`] of the
/// f32 one on a fixed observation.
///
/// # Errors
/// An unreadable checkpoint, an existing non-empty `out`, or a failed check.
pub fn ship_act(act: &Path, out: &Path, max_mb: f64) -> Result<ShipReport> {
    let output = guarded_io::Output::folder(out).open()?;
    let (policy, mut info) = ActPolicy::load(act, tch::Device::Cpu)?;
    info.weights = WeightStorage::F16;
    let (mut megabytes, mut worst) = (0.0, 0.0);
    // Saved and checked in a temporary folder: a copy that fails a check never lands.
    output.replace_folder(|tmp| {
        policy.save(tmp, &info)?;
        let weights = tmp.join(WEIGHTS_FILE);
        megabytes = std::fs::metadata(&weights)?.len() as f64 / 1e6;
        ensure!(megabytes <= max_mb, "the f16 weights are {megabytes:.1} MB, over the {max_mb} MB limit");
        let (shipped, _) = ActPolicy::load(tmp, tch::Device::Cpu)?;
        let c = policy.config();
        let (h, w) = (c.image_height as usize, c.image_width as usize);
        let frame: Vec<u8> = (0..h * w * 3).map(|i| (i * 31 % 251) as u8).collect();
        let qpos = [[0.1f64; 14]];
        let a = policy.infer_frames(&qpos, &[&frame])?.chunk(0);
        let b = shipped.infer_frames(&qpos, &[&frame])?.chunk(0);
        worst = a.iter().flatten().zip(b.iter().flatten()).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        ensure!(worst < MAX_F16_ACTION_CHANGE, "the f16 copy moves an action by {worst:.4} rad");
        Ok(())
    })?;
    Ok(ShipReport { megabytes, worst_action_change: worst, step: info.step, val_loss: info.val_loss })
}
