//! Selector training presets: `host-harness/presets/selector/<name>.toml`,
//! embedded in the binary (see [`crate::presets`]).

use anyhow::{ensure, Context, Result};
use serde::{Deserialize, Serialize};

/// The schedule and size a preset fixes; everything else is
/// [`super::config::SelectorTrainConfig`]'s default.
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

impl SelectorPreset {
    /// Loads a preset by name (`smoke`, `cpu`, `paper`) or by path to a TOML file.
    ///
    /// # Errors
    /// Fails when the file is missing, is not valid TOML, has unknown or
    /// missing keys, or holds a zero count.
    pub fn load(name_or_path: &str) -> Result<Self> {
        let (text, origin) = crate::presets::text(crate::presets::Family::Selector, name_or_path)?;
        let json = crate::presets::toml_to_json(&text, &origin)?;
        let preset: Self = serde_json::from_value(json).with_context(|| format!("{origin}: bad selector preset"))?;
        preset.validate().with_context(|| origin.clone())?;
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
