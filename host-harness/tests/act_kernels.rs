//! ACT's inference on oneDNN (`--act-kernels onednn`) against ATen's own
//! kernels, the numerics of every committed result: the same network, other
//! summation orders. Its own test binary, because the kernel choice is
//! process-wide.

use std::path::Path;

use host_harness::act::policy::ActPolicy;
use host_harness::numerics::kernels::set_act_kernels;
use host_harness::numerics::{self, ActKernels, Fingerprint, Settings};
use host_harness::sim::env::{AlohaEnv, EnvConfig};
use host_harness::sim::task::TaskId;
use tch::{Device, Tensor};

/// The largest |difference| allowed between the two kernels' outputs, in
/// normalised action units and in selector-feature units (issue 30's bar;
/// measured: under 4e-6).
const TOLERANCE: f64 = 1e-5;

/// Normalised chunks [B, K, 14] and selector features [B, 3d] of `policy`
/// on `qpos` and `frames` under `kernels`.
fn infer(policy: &ActPolicy, kernels: ActKernels, qpos: &[[f64; 14]], frames: &[&[u8]]) -> (Tensor, Tensor) {
    set_act_kernels(kernels);
    let out = policy.infer_frames(qpos, frames).unwrap();
    (policy.normalization().normalize_actions(&out.chunks), out.features)
}

fn max_abs_difference(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

#[test]
fn onednn_inference_matches_aten_and_has_its_own_fingerprint() {
    numerics::apply(Settings::default()).unwrap();
    let aten = Fingerprint::this_process();
    assert!(!aten.dispatch.contains_key("act_kernels"), "ATen's kernels keep the fingerprint of earlier results");

    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for task in ["sim_transfer_cube_human", "sim_insertion_scripted"] {
        let (policy, _) = ActPolicy::load(&root.join("weights/act").join(task), Device::Cpu).unwrap();
        let render = policy.config().render_settings();
        let mut env =
            AlohaEnv::new(task.parse::<TaskId>().unwrap().task, EnvConfig { render, ..EnvConfig::default() }).unwrap();
        // Four reset states; batch 4 and batch 1 (the evaluation's shape).
        let mut qpos = Vec::new();
        let mut frames = Vec::new();
        for seed in 0..4 {
            qpos.push(env.reset(seed).unwrap().qpos);
            frames.push(env.render_top().unwrap().to_vec());
        }
        let frame_refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
        for batch in [1, 4] {
            let (q, f) = (&qpos[..batch], &frame_refs[..batch]);
            let (chunks_aten, features_aten) = infer(&policy, ActKernels::Aten, q, f);
            let (chunks_dnn, features_dnn) = infer(&policy, ActKernels::Onednn, q, f);
            let chunk_diff = max_abs_difference(&chunks_aten, &chunks_dnn);
            let feature_diff = max_abs_difference(&features_aten, &features_dnn);
            println!("{task} batch {batch}: max |difference| chunks {chunk_diff:.2e}, features {feature_diff:.2e}");
            assert!(chunk_diff < TOLERANCE, "{task} batch {batch}: chunks differ by {chunk_diff:e}");
            assert!(feature_diff < TOLERANCE, "{task} batch {batch}: features differ by {feature_diff:e}");
            assert!(chunk_diff > 0.0, "{task}: the oneDNN path computed ATen's bits; is it in use?");
        }
    }

    set_act_kernels(ActKernels::Onednn);
    let onednn = Fingerprint::this_process();
    assert_eq!(onednn.dispatch.get("act_kernels").map(String::as_str), Some("onednn"));
    assert_ne!(onednn.probe, aten.probe, "the probe runs ACT's kernels, so it tells the two apart");
    assert!(!onednn.pairs_with(&aten));
    assert_ne!(onednn.label(), aten.label());
}
