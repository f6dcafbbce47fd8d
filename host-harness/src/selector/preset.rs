//! Selector training presets: `host-harness/presets/selector/<name>.toml`.

use std::path::{Path, PathBuf};

use anyhow::{ensure, Context, Result};
use serde::{Deserialize, Serialize};

/// The schedule and size a preset fixes; everything else is
/// [`super::train::SelectorTrainConfig`]'s default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SelectorPreset {
    /// What the preset is for and why its values were chosen.
    #[serde(default)]
    pub description: String,
    /// PPO iterations.
    pub iterations: usize,
    /// Episodes collected per iteration.
    pub episodes_per_iteration: usize,
    /// Environments run side by side (ACT is batched over them).
    pub num_envs: usize,
    /// Hidden width H of actor and critic.
    pub hidden_dim: usize,
    /// Warm-up episodes (random k') that measure the feature normalisation.
    pub warmup_episodes: usize,
}

/// The folder of the shipped selector presets.
pub fn presets_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("presets").join("selector")
}

impl SelectorPreset {
    /// Loads a preset by name (`smoke`, `cpu`, `paper`) or by path to a TOML file.
    ///
    /// # Errors
    /// Fails when the file is missing, is not valid TOML, has unknown or
    /// missing keys, or holds a zero count.
    pub fn load(name_or_path: &str) -> Result<Self> {
        let path = crate::act::config::preset_path(name_or_path, &presets_dir());
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read selector preset {name_or_path:?} ({})", path.display()))?;
        let origin = path.display().to_string();
        let json = crate::act::config::toml_to_json(&text, &origin)?;
        let preset: Self = serde_json::from_value(json).with_context(|| format!("{origin}: bad selector preset"))?;
        preset.validate().with_context(|| path.display().to_string())?;
        Ok(preset)
    }

    /// Checks the counts.
    ///
    /// # Errors
    /// Names the first zero count.
    pub fn validate(&self) -> Result<()> {
        for (name, value) in [
            ("iterations", self.iterations),
            ("episodes_per_iteration", self.episodes_per_iteration),
            ("num_envs", self.num_envs),
            ("hidden_dim", self.hidden_dim),
        ] {
            ensure!(value > 0, "{name} must be positive");
        }
        Ok(())
    }
}
