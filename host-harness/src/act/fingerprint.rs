//! The numerics fingerprint of a policy in this process: the environment
//! `numerics` sets up, the kernels the policy's inference runs on, the
//! probe through them, and OpenVINO's identity when OpenVINO runs ACT. Computed here, beside the
//! OpenVINO network it may compile: `numerics` keeps the fingerprint's data
//! and the environment, and builds no model.

use std::collections::BTreeMap;

use anyhow::{bail, Result};

use super::kernels::ActKernels;
use super::probe;
use crate::numerics::{self, libtorch, Cpu, Fingerprint, DISPATCH_VARIABLES};

/// The fingerprint of ACT's inference on `kernels` in this process (runs
/// the probe: a few milliseconds).
pub fn of(kernels: ActKernels) -> Fingerprint {
    let mut dispatch: BTreeMap<String, String> = DISPATCH_VARIABLES
        .iter()
        .map(|v| (v.to_string(), std::env::var(v).unwrap_or_else(|_| "unset".to_string())))
        .collect();
    dispatch.insert("onednn".into(), if libtorch::onednn_enabled() { "on" } else { "off" }.into());
    // Recorded only off ATen's kernels, so that every fingerprint from
    // before the choice existed keeps its label (not off the default,
    // which has moved).
    if kernels != ActKernels::Aten {
        dispatch.insert("act_kernels".into(), kernels.name().into());
    }
    let mut probe = probe::probe_hash(kernels);
    if kernels == ActKernels::Openvino {
        // OpenVINO's version and its own probe: the network's bits come from it.
        let (version, hash) = openvino_identity().unwrap_or_else(|e| (format!("unavailable ({e})"), "none".into()));
        dispatch.insert("openvino".into(), version);
        probe = format!("{probe}+{hash}");
    }
    Fingerprint {
        mode: numerics::current_mode(),
        libtorch: libtorch::libtorch_version().to_string(),
        mkl: libtorch::mkl_version(),
        threads: tch::get_num_threads(),
        dispatch,
        probe,
        cpu: Cpu::this(),
    }
}

/// OpenVINO's version and its probe hash at this process's thread count,
/// computed once per process (the first call loads OpenVINO and compiles
/// the probe network).
///
/// # Errors
/// OpenVINO is missing or its probe fails.
pub fn openvino_identity() -> Result<(String, String), String> {
    static IDENTITY: std::sync::OnceLock<Result<(String, String), String>> = std::sync::OnceLock::new();
    IDENTITY
        .get_or_init(|| {
            let version = super::openvino::version().map_err(|e| format!("{e:#}"))?;
            let hash = super::openvino::probe_hash(tch::get_num_threads()).map_err(|e| format!("{e:#}"))?;
            Ok((version, hash))
        })
        .clone()
}

/// Checks that a training run recorded under `recorded` (in `dir`) may be
/// resumed in this process on `kernels`: a resumed run repeats the
/// uninterrupted one bit for bit only under the same numerics. A run from before fingerprints is
/// resumed with a warning.
///
/// # Errors
/// The fingerprints differ; the message names the fields.
pub fn check_resume(recorded: Option<&Fingerprint>, dir: &std::path::Path, kernels: ActKernels) -> Result<()> {
    let Some(recorded) = recorded else {
        eprintln!("warning: {} records no numerics fingerprint; resuming without checking it", dir.display());
        return Ok(());
    };
    let here = of(kernels);
    let why = recorded.differences(&here);
    if !why.is_empty() {
        bail!(
            "cannot resume {}: it was trained under other numerics ({}); resume it with the same --numerics and \
             --threads on a machine whose fingerprint matches (`host-harness numerics`), or start a new --out",
            dir.display(),
            why.join("; ")
        );
    }
    Ok(())
}
