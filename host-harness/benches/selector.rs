//! selector-core `select` (f32 and q8) against a tch forward pass of the same
//! MLP at batch 1, at the paper size (D = 1536, H = 512, C = 6: 1.31 M MACs)
//! and the CPU-preset size (D = 768, H = 256), and the memory bandwidth that
//! bounds the f32 kernel. One thread throughout.
//!
//! `cargo bench -p host-harness --bench selector`

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use selector_core::encode::SelectorParams;
use selector_core::testkit::{encode, features, random_params, Rng};
use selector_core::{Kind, Model, Scratch, PAPER_CANDIDATES};
use tch::{nn, nn::Module, Device, Kind as TchKind, Tensor};

/// The same MLP in tch: three Linear -> ReLU blocks and the head, with the
/// normalisation folded in as a first affine step.
fn tch_mlp(params: &SelectorParams) -> (nn::VarStore, impl Fn(&Tensor) -> Tensor) {
    let vs = nn::VarStore::new(Device::Cpu);
    let root = vs.root();
    let layers: Vec<nn::Linear> = params
        .layers
        .iter()
        .enumerate()
        .map(|(i, l)| {
            let mut lin = nn::linear(&root / format!("l{i}"), l.in_dim as i64, l.out_dim as i64, Default::default());
            tch::no_grad(|| {
                lin.ws.copy_(&Tensor::from_slice(&l.weight).reshape([l.out_dim as i64, l.in_dim as i64]));
                if let Some(b) = &mut lin.bs {
                    b.copy_(&Tensor::from_slice(&l.bias));
                }
            });
            lin
        })
        .collect();
    let norm = params.normalization.as_ref().map(|n| (Tensor::from_slice(&n.mean), Tensor::from_slice(&n.std)));
    let forward = move |x: &Tensor| {
        let mut h = match &norm {
            Some((m, s)) => (x - m) / s,
            None => x.shallow_clone(),
        };
        for (i, l) in layers.iter().enumerate() {
            h = l.forward(&h);
            if i + 1 < layers.len() {
                h = h.relu();
            }
        }
        h
    };
    (vs, forward)
}

fn bench(c: &mut Criterion) {
    tch::set_num_threads(1);
    let mut group = c.benchmark_group("select");
    for (name, d, h) in [("paper", 1536usize, 512usize), ("cpu", 768, 256)] {
        let mut rng = Rng(42);
        let params = random_params(&mut rng, d, h, &PAPER_CANDIDATES, 100);
        let calibration = features(&mut rng, &params, 256);
        let x = features(&mut rng, &params, 1).remove(0);
        let mut scratch = Box::new(Scratch::<1536, 512>::new());
        for kind in [Kind::F32, Kind::Q8] {
            let image = encode(&params, kind, &calibration);
            let model = Model::<1536, 512>::decode(image.as_bytes()).expect("valid image");
            group.bench_with_input(BenchmarkId::new(format!("{kind:?}").to_lowercase(), name), &x, |b, x| {
                b.iter(|| model.select(std::hint::black_box(x), &mut scratch).expect("select"))
            });
            if kind == Kind::Q8 {
                // The x86-64 baseline q8 kernel (SSE2), for comparison.
                selector_core::mlp::cpu::set_avx2(false);
                group.bench_with_input(BenchmarkId::new("q8_sse2", name), &x, |b, x| {
                    b.iter(|| model.select(std::hint::black_box(x), &mut scratch).expect("select"))
                });
                selector_core::mlp::cpu::set_avx2(true);
            }
        }
        let (_vs, forward) = tch_mlp(&params);
        let xt = Tensor::from_slice(&x).reshape([1, d as i64]).to_kind(TchKind::Float);
        group.bench_with_input(BenchmarkId::new("tch_batch1", name), &xt, |b, xt| {
            b.iter(|| tch::no_grad(|| forward(xt).argmax(-1, false).int64_value(&[0])))
        });
    }
    group.finish();

    // The bound on f32: reading as many bytes as the paper-size f32 weights
    // (5.25 MB, past L2) once, summed 8 lanes at a time: the best any
    // kernel that reads its f32 weights straight from the image can do.
    let bytes = 1536 * 512 + 2 * 512 * 512 + 512 * 6;
    let words: Vec<u32> = (0..bytes as u32).collect();
    let mut group = c.benchmark_group("bandwidth");
    group.throughput(criterion::Throughput::Bytes((bytes * 4) as u64));
    group.bench_function("read_paper_f32_weights", |b| {
        b.iter(|| {
            let (blocks, _) = std::hint::black_box(&words[..]).as_chunks::<8>();
            let mut acc = [0u32; 8];
            for blk in blocks {
                for (a, &w) in acc.iter_mut().zip(blk) {
                    *a ^= w;
                }
            }
            acc
        })
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).warm_up_time(std::time::Duration::from_secs(1)).measurement_time(std::time::Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);
