//! ACT's inference on oneDNN (`--act-kernels onednn`) and on OpenVINO
//! (`--act-kernels openvino`) against ATen's own kernels, the numerics of
//! every committed result: the same network, other summation orders. The
//! kernels are each policy's choice, so one process runs all three.

use std::path::Path;

use host_harness::act::fingerprint;
use host_harness::act::kernels::ActKernels;
use host_harness::act::policy::ActPolicy;
use host_harness::numerics::{self, Settings};
use host_harness::sim::env::{AlohaEnv, EnvConfig};
use host_harness::sim::task::TaskId;
use tch::{Device, Tensor};

/// The largest |difference| allowed between the two kernels' outputs, in
/// normalised action units and in selector-feature units (issue 30's bar;
/// measured: under 4e-6).
const TOLERANCE: f64 = 1e-5;

/// Normalised chunks [B, K, 14] and selector features [B, 3d] of `policy`
/// on `qpos` and `frames` under `kernels`.
fn infer(policy: &mut ActPolicy, kernels: ActKernels, qpos: &[[f64; 14]], frames: &[&[u8]]) -> (Tensor, Tensor) {
    policy.set_kernels(kernels);
    let out = policy.infer_frames(qpos, frames).unwrap();
    (policy.normalization().normalize_actions(&out.chunks), out.features)
}

fn max_abs_difference(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

#[test]
fn onednn_inference_matches_aten_and_has_its_own_fingerprint() {
    numerics::apply(Settings::default()).unwrap();
    let aten = fingerprint::of(ActKernels::Aten);
    assert!(!aten.dispatch.contains_key("act_kernels"), "ATen's kernels keep the fingerprint of earlier results");

    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for task in ["sim_transfer_cube_human", "sim_insertion_scripted"] {
        let (mut policy, _) = ActPolicy::load(&root.join("weights/act").join(task), Device::Cpu).unwrap();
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
            let (chunks_aten, features_aten) = infer(&mut policy, ActKernels::Aten, q, f);
            for kernels in [ActKernels::Onednn, ActKernels::Openvino] {
                let (chunks, features) = infer(&mut policy, kernels, q, f);
                let chunk_diff = max_abs_difference(&chunks_aten, &chunks);
                let feature_diff = max_abs_difference(&features_aten, &features);
                println!(
                    "{task} batch {batch} {kernels}: max |difference| chunks {chunk_diff:.2e}, features {feature_diff:.2e}"
                );
                assert!(chunk_diff < TOLERANCE, "{task} batch {batch} {kernels}: chunks differ by {chunk_diff:e}");
                assert!(
                    feature_diff < TOLERANCE,
                    "{task} batch {batch} {kernels}: features differ by {feature_diff:e}"
                );
                assert!(chunk_diff > 0.0, "{task} {kernels}: computed ATen's bits; is it in use?");
            }
        }
    }

    let onednn = fingerprint::of(ActKernels::Onednn);
    assert_eq!(onednn.dispatch.get("act_kernels").map(String::as_str), Some("onednn"));
    assert_ne!(onednn.probe, aten.probe, "the probe runs ACT's kernels, so it tells the two apart");
    assert!(!onednn.pairs_with(&aten));
    assert_ne!(onednn.label(), aten.label());

    let openvino = fingerprint::of(ActKernels::Openvino);
    assert_eq!(openvino.dispatch.get("act_kernels").map(String::as_str), Some("openvino"));
    let version = openvino.dispatch.get("openvino").expect("the OpenVINO version is recorded");
    assert!(version.starts_with("2026.5"), "{version}");
    assert!(openvino.probe.starts_with(&aten.probe) && openvino.probe.len() > aten.probe.len(), "{}", openvino.probe);
    assert!(!openvino.pairs_with(&aten) && !openvino.pairs_with(&onednn));
}

/// A policy whose weights may change (an optimiser holds them mutably)
/// drops its compiled OpenVINO graphs, so inference never runs stale weights.
#[test]
fn openvino_recompiles_after_the_weights_change() {
    let config = host_harness::act::config::Preset::load("smoke").unwrap().model;
    let normalization = host_harness::act::policy::Normalization::identity();
    tch::manual_seed(1);
    let mut policy = ActPolicy::new(&config, normalization, Device::Cpu).unwrap();
    let (h, w) = (config.image_height as usize, config.image_width as usize);
    let frame: Vec<u8> = (0..h * w * 3).map(|i| (i % 251) as u8).collect();
    let qpos = [[0.1f64; 14]];
    let (before, _) = infer(&mut policy, ActKernels::Openvino, &qpos, &[&frame]);
    tch::no_grad(|| {
        for (_, mut t) in policy.var_store_mut().variables() {
            let _ = t.g_mul_scalar_(1.02);
        }
    });
    let (after_aten, _) = infer(&mut policy, ActKernels::Aten, &qpos, &[&frame]);
    let (after, _) = infer(&mut policy, ActKernels::Openvino, &qpos, &[&frame]);
    assert!(max_abs_difference(&before, &after) > 1e-4, "the new weights changed nothing");
    assert!(max_abs_difference(&after, &after_aten) < TOLERANCE, "OpenVINO ran the old weights");
}
