//! Facts about this machine that benchmark reports keep.

/// The 1-minute load average (Linux `/proc/loadavg`), kept in benchmark
/// reports: other work on the machine slows every number in them.
pub fn load_average_1min() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// Logical CPUs available to this process.
pub fn cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// One core's measured f32 peak in GFLOP/s: independent 8-wide fused
/// multiply-adds (AVX2 + FMA), the best of 5 runs of about 20 ms. `None`
/// on a CPU without AVX2 and FMA. The reports' fraction of peak divides by it.
pub fn f32_peak_gflops() -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
        const ITERATIONS: u64 = 2_000_000;
        let best = (0..5)
            .map(|_| {
                let start = std::time::Instant::now();
                // SAFETY: AVX2 and FMA were detected just above.
                // black_box before the clock: the pure loop may not sink past it.
                std::hint::black_box(unsafe { fma_loop(std::hint::black_box(ITERATIONS)) });
                start.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min);
        // 12 accumulators x 8 lanes x 2 operations per iteration.
        return Some((ITERATIONS * 12 * 8 * 2) as f64 / best / 1e9);
    }
    None
}

/// `iterations` rounds of 12 independent 8-wide FMAs (enough chains to hide
/// the FMA latency on two FMA ports); returns a lane so the work is kept.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_loop(iterations: u64) -> f32 {
    use std::arch::x86_64::{_mm256_add_ps, _mm256_cvtss_f32, _mm256_fmadd_ps, _mm256_set1_ps};
    let (a, b) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
    let mut acc = [_mm256_set1_ps(1.0); 12];
    for _ in 0..iterations {
        for x in acc.iter_mut() {
            *x = _mm256_fmadd_ps(*x, a, b);
        }
    }
    let mut sum = acc[0];
    for x in &acc[1..] {
        sum = _mm256_add_ps(sum, *x);
    }
    _mm256_cvtss_f32(sum)
}
