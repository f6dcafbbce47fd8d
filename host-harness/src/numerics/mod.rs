//! ACT's numerics: which CPU kernels libtorch runs, set before it starts,
//! and the fingerprint every result records.
//!
//! libtorch picks its kernels by the CPU it finds: ATen's vector kernels
//! (`ATEN_CPU_CAPABILITY`), oneDNN's convolutions (`ONEDNN_MAX_CPU_ISA`, and
//! cache-size-dependent blocking) and MKL's GEMM (`MKL_CBWR`). So the same
//! binary and weights give other bits on another CPU. Two modes:
//!
//! - [`Mode::Portable`] (the default): the settings of [`PORTABLE_SETTINGS`]
//!   (ATen's AVX2 kernels, oneDNN capped at AVX2, MKL's `COMPATIBLE`
//!   conditional-numerical-reproducibility branch) and one thread unless
//!   `--threads` says otherwise. Meant to give the same bits on every x86-64
//!   CPU with AVX2 and FMA; docs/numerics.md says how that was checked.
//! - [`Mode::Native`]: libtorch's own choices for this CPU (faster, not
//!   reproducible elsewhere).
//!
//! Variables are read by libtorch when it first runs a kernel, so
//! [`apply`] must run before any tensor work: `main` calls it first.
//! A [`Fingerprint`] records the mode, the versions, the thread count,
//! every dispatch setting in force, the CPU, and the hash of a probe
//! network (`act::probe`, which runs the kernels a policy runs).

mod fingerprint;
pub mod libtorch;

use anyhow::{bail, Result};
pub use fingerprint::{fnv1a, Cpu, Fingerprint};
use serde::{Deserialize, Serialize};

/// How libtorch's CPU kernels are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Fixed kernels, the same bits on every x86-64 CPU with AVX2 and FMA.
    Portable,
    /// libtorch's choice for this CPU.
    Native,
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Mode::Portable => "portable",
            Mode::Native => "native",
        })
    }
}

/// The environment variables that steer libtorch's CPU dispatch, recorded
/// in every fingerprint (`unset` where absent).
pub const DISPATCH_VARIABLES: [&str; 7] = [
    "ATEN_CPU_CAPABILITY",
    "ONEDNN_MAX_CPU_ISA",
    "DNNL_MAX_CPU_ISA",
    "ONEDNN_DEFAULT_FPMATH_MODE",
    "MKL_CBWR",
    "MKL_ENABLE_INSTRUCTIONS",
    "MKL_DEBUG_CPU_TYPE",
];

/// What portable mode sets (the other [`DISPATCH_VARIABLES`] must be unset).
/// MKL honours its AVX2 branch on Intel CPUs only (AMD got other bits), so
/// portable mode takes `COMPATIBLE`, the one branch documented to give the
/// same results on every CPU.
pub const PORTABLE_SETTINGS: [(&str, &str); 3] =
    [("ATEN_CPU_CAPABILITY", "avx2"), ("ONEDNN_MAX_CPU_ISA", "AVX2"), ("MKL_CBWR", "COMPATIBLE")];

/// libtorch's intra-op threads in portable mode unless `--threads` is given.
pub const PORTABLE_THREADS: i32 = 1;

/// The numerics a process runs with (see [`apply`]). Which kernels ACT's
/// layers run on is each policy's own choice (`act::kernels`), not the
/// process's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Settings {
    /// The mode.
    pub mode: Mode,
    /// libtorch intra-op threads (`None`: the mode's default).
    pub threads: Option<i32>,
}

impl Default for Settings {
    fn default() -> Self {
        Self { mode: Mode::Portable, threads: None }
    }
}

/// Sets the mode's variables and the thread count. Call it
/// first in `main`, before any other thread starts and before libtorch runs.
///
/// # Errors
/// Portable mode with a dispatch variable already set to another value (it
/// would not be portable), or a thread count below 1.
pub fn apply(settings: Settings) -> Result<()> {
    if let Some(n) = settings.threads {
        if n < 1 {
            bail!("--threads {n}: libtorch needs at least one thread");
        }
    }
    if settings.mode == Mode::Portable {
        for var in DISPATCH_VARIABLES {
            let wanted = PORTABLE_SETTINGS.iter().find(|(name, _)| *name == var).map(|(_, v)| *v);
            match (std::env::var(var).ok(), wanted) {
                (Some(have), Some(want)) if have != want => bail!(
                    "{var}={have} is set, but portable numerics set {var}={want}; unset it, or pass \
                     --numerics native to run libtorch's own choice"
                ),
                (Some(have), None) => bail!(
                    "{var}={have} is set, but portable numerics need it unset; unset it, or pass --numerics native"
                ),
                _ => {}
            }
        }
        for (var, value) in PORTABLE_SETTINGS {
            // Single-threaded here: `apply` runs first in main.
            std::env::set_var(var, value);
        }
        tch::set_num_threads(settings.threads.unwrap_or(PORTABLE_THREADS));
    } else if let Some(n) = settings.threads {
        tch::set_num_threads(n);
    }
    Ok(())
}

/// The mode this process runs in: portable when every portable variable is
/// in force, native otherwise.
pub fn current_mode() -> Mode {
    let portable_vars = PORTABLE_SETTINGS.iter().all(|(var, value)| std::env::var(var).is_ok_and(|v| v == *value));
    if portable_vars {
        Mode::Portable
    } else {
        Mode::Native
    }
}
