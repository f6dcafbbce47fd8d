//! Diagnostic: the loss of a trained ACT on the same batches with dropout
//! on (training mode) and off (evaluation mode), and the L1 of inference
//! (z = 0) against the targets.
//! `cargo run --release -p host-harness --example act_modes -- ACT_DIR DATA_DIR [EPISODES]`
use anyhow::Result;
use host_harness::act::kernels::Pass;
use host_harness::act::policy::ActPolicy;
use host_harness::act::train::{batch_loss, batch_rng, sample_batch, DataSet};
use tch::Kind;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (policy, info) = ActPolicy::load(args[1].as_ref(), tch::Device::Cpu)?;
    let c = policy.config().clone();
    let data = DataSet::load(args[2].as_ref(), c.image_height as usize, c.image_width as usize)?;
    let n: usize = args.get(3).map_or(Ok(data.episodes.len()), |s| s.parse())?;
    println!("checkpoint step {} val {:?}; {} episodes", info.step, info.val_loss, n);
    let episodes: Vec<usize> = (0..n).collect();
    let (mut train_mode, mut eval_mode, mut infer_l1, mut hidden_l1) = (0.0, 0.0, 0.0, 0.0);
    let batches = 10;
    for i in 0..batches {
        let batch =
            sample_batch(&data, &episodes, 8, c.chunk_size as usize, c.latent_dim as usize, &mut batch_rng(7, i));
        tch::manual_seed(i as i64);
        let t = tch::no_grad(|| batch_loss(&policy, &batch, true))?;
        let e = tch::no_grad(|| batch_loss(&policy, &batch, false))?;
        train_mode += t.l1.double_value(&[]);
        eval_mode += e.l1.double_value(&[]);
        let norm = policy.normalization();
        let out = tch::no_grad(|| {
            policy.model().forward_inference(&norm.normalize_qpos(&batch.qpos), &batch.images, policy.kernels())
        })?;
        let target = norm.normalize_actions(&batch.actions);
        let valid = batch.is_pad.logical_not().to_kind(Kind::Float).unsqueeze(-1);
        let l1 = ((out.actions - &target).abs() * &valid).sum(Kind::Float) / (valid.sum(Kind::Float) * 14.0);
        infer_l1 += l1.double_value(&[]);
        // Training mode with the targets hidden from the CVAE encoder: does
        // dropout itself, not the latent, give the low training loss?
        let q = norm.normalize_qpos(&batch.qpos);
        let hidden = tch::no_grad(|| {
            policy.model().forward_train(
                &q,
                &batch.images,
                &target.zeros_like(),
                &batch.is_pad,
                &batch.noise,
                Pass::Train,
            )
        })?;
        let l1 = ((hidden.actions - &target).abs() * &valid).sum(Kind::Float) / (valid.sum(Kind::Float) * 14.0);
        hidden_l1 += l1.double_value(&[]);
    }
    let b = batches as f64;
    println!(
        "L1 (normalised): training mode {:.4}, evaluation mode {:.4}, inference z=0 {:.4}, training mode with targets hidden from the CVAE {:.4}",
        train_mode / b,
        eval_mode / b,
        infer_l1 / b,
        hidden_l1 / b
    );
    Ok(())
}
