//! Times ACT's (cpu preset) operations one by one under the dispatch
//! variables of the environment: Linear through MKL (ATen's path) and
//! through oneDNN, the attention matmuls, and the backbone's convolutions.
//! Run it under portable numerics' settings to see where the time goes:
//! `ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 MKL_CBWR=COMPATIBLE
//! target/release/examples/act_kernels`.
use std::time::Instant;
use tch::{Device, Kind, Tensor};

/// Median milliseconds of `f` over `reps` runs after one warm-up, and its last output.
fn time<F: Fn() -> Tensor>(f: F, reps: usize) -> (f64, Tensor) {
    let mut out = f();
    let mut ts = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        out = f();
        ts.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ts.sort_by(f64::total_cmp);
    (ts[reps / 2], out)
}

fn randn(shape: &[i64]) -> Tensor {
    Tensor::randn(shape, (Kind::Float, Device::Cpu))
}

fn main() {
    tch::set_num_threads(1);
    tch::manual_seed(0);
    println!("linear [rows x in x out]: MKL vs oneDNN (ms, GFLOP/s), max |difference|");
    for (m, k, n) in [(82, 256, 256), (82, 256, 1024), (82, 1024, 256), (100, 256, 1024), (800, 256, 1024)] {
        let (x, w, b) = (randn(&[m, k]), randn(&[n, k]) * 0.05, randn(&[n]));
        let (t_mkl, y_mkl) = time(|| x.linear(&w, Some(&b)), 200);
        let (t_dnn, y_dnn) = time(|| x.to_mkldnn().mkldnn_linear(&w, Some(&b)).to_dense(None, false), 200);
        let gflop = 2.0 * (m * k * n) as f64 / 1e6;
        let diff = (&y_mkl - &y_dnn).abs().max().double_value(&[]);
        println!("  {m}x{k}x{n}: {t_mkl:.3} ({:.0}) vs {t_dnn:.3} ({:.0}), {diff:.1e}", gflop / t_mkl, gflop / t_dnn);
    }
    println!("attention matmuls [batch x heads x Lq x Lk], head dim 32 (ms)");
    for (b, lq, lk) in [(1, 82, 82), (1, 100, 100), (1, 100, 82), (8, 82, 82)] {
        let (q, k) = (randn(&[b, 8, lq, 32]), randn(&[b, 8, lk, 32]));
        let (t_scores, scores) = time(|| q.matmul(&k.transpose(-2, -1)), 200);
        let (t_context, _) = time(|| scores.softmax(-1, Kind::Float).matmul(&k), 200);
        // The scores as a grouped 1x1 convolution on oneDNN: one group per
        // (batch, head), the keys as its filters.
        let g = b * 8;
        let (t_conv, scores_t) = time(
            || {
                let input = q.permute([0, 1, 3, 2]).reshape([1, g * 32, lq, 1]); // [1, G dh, Lq, 1]
                let filters = k.reshape([g * lk, 32, 1, 1]);
                input.mkldnn_convolution(&filters, None::<Tensor>, [0, 0], [1, 1], [1, 1], g)
            },
            200,
        );
        let diff = (scores_t.view([b, 8, lk, lq]).transpose(2, 3) - &scores).abs().max().double_value(&[]);
        println!(
            "  {b}x8x{lq}x{lk}: scores {t_scores:.3}, softmax + context {t_context:.3}; scores as a grouped convolution {t_conv:.3} ({diff:.1e})"
        );
    }
    println!("backbone convolutions, 3x3 [batch, in, out, H x W of the input, stride] (ms, GFLOP/s)");
    for (b, ci, co, h, w, s) in [
        (8, 256, 256, 8, 10, 1),
        (1, 5, 32, 120, 160, 2),
        (1, 32, 32, 60, 80, 1),
        (1, 32, 64, 60, 80, 2),
        (1, 64, 64, 30, 40, 1),
        (1, 64, 128, 30, 40, 2),
        (1, 128, 128, 15, 20, 1),
        (1, 128, 256, 15, 20, 2),
        (1, 256, 256, 8, 10, 1),
    ] {
        let (x, wt, bias) = (randn(&[b, ci, h, w]), randn(&[co, ci, 3, 3]) * 0.05, randn(&[co]));
        let (t, y) = time(|| x.conv2d(&wt, Some(&bias), [s, s], [1, 1], [1, 1], 1), 100);
        let (t_dnn, y_dnn) = time(|| x.mkldnn_convolution(&wt, Some(&bias), [1, 1], [s, s], [1, 1], 1), 100);
        let diff = (&y - &y_dnn).abs().max().double_value(&[]);
        let cl = |t: &Tensor| t.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2]);
        let (x_cl, w_cl) = (cl(&x), cl(&wt));
        let (t_cl, y_cl) = time(|| x_cl.mkldnn_convolution(&w_cl, Some(&bias), [1, 1], [s, s], [1, 1], 1), 100);
        let (t_gn_cl, _) = time(|| y_cl.group_norm(8, None::<Tensor>, None::<Tensor>, 1e-5, false).relu(), 100);
        let cl_diff = (&y - &y_cl).abs().max().double_value(&[]);
        println!(
            "    channels-last: conv {t_cl:.3}, group norm + ReLU {t_gn_cl:.3}, {cl_diff:.1e}, out strides {:?}",
            y_cl.stride()
        );
        let (ho, wo) = (y.size()[2], y.size()[3]);
        let gflop = 2.0 * (b * co * ho * wo * ci * 9) as f64 / 1e6;
        let (t_gn, _) = time(|| y.group_norm(8, None::<Tensor>, None::<Tensor>, 1e-5, false).relu(), 100);
        println!(
            "  {b}x{ci}->{co} at {h}x{w} /{s}: ATen {t:.3} ({:.0}), oneDNN {t_dnn:.3} ({:.0}), {diff:.1e}; group norm + ReLU {t_gn:.3}",
            gflop / t,
            gflop / t_dnn
        );
    }
}
