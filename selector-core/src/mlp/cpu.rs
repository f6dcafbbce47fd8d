//! Which x86_64 vector extensions this CPU has, checked once at run time.
//! (std's `is_x86_feature_detected!` needs std; this reads CPUID and XCR0 as it does.)
#![allow(unsafe_code)]

use core::arch::x86_64::{__cpuid, __cpuid_count, _xgetbv};
use core::sync::atomic::{AtomicU8, Ordering};

/// 0: not yet checked, 1: no AVX2, 2: AVX2.
static AVX2: AtomicU8 = AtomicU8::new(0);

/// Turns the AVX2 kernels off (or back on, where the CPU has AVX2): for
/// benchmarks and for tests that compare them with the SSE2 ones. Results are
/// the same either way.
pub fn set_avx2(enabled: bool) {
    let available = detect_avx2();
    AVX2.store(if enabled && available { 2 } else { 1 }, Ordering::Relaxed);
}

/// Whether the AVX2 kernels run: the CPU and the OS support AVX2 (CPUID and
/// XCR0, as std's `is_x86_feature_detected!` checks them; that macro needs
/// std) and [`set_avx2`] did not turn them off.
pub fn has_avx2() -> bool {
    match AVX2.load(Ordering::Relaxed) {
        0 => {
            let yes = detect_avx2();
            AVX2.store(if yes { 2 } else { 1 }, Ordering::Relaxed);
            yes
        }
        v => v == 2,
    }
}

fn detect_avx2() -> bool {
    let leaf1 = __cpuid(1);
    let osxsave_and_avx = (leaf1.ecx & (1 << 27)) != 0 && (leaf1.ecx & (1 << 28)) != 0;
    if !osxsave_and_avx {
        return false;
    }
    // SAFETY: OSXSAVE is set, so XGETBV is enabled.
    let xcr0 = unsafe { xgetbv0() };
    if xcr0 & 0b110 != 0b110 {
        return false; // the OS does not save the YMM state
    }
    // A CPU whose largest leaf is below 7 answers zeros here: "no AVX2".
    let leaf7 = __cpuid_count(7, 0);
    (leaf7.ebx & (1 << 5)) != 0
}

#[target_feature(enable = "xsave")]
unsafe fn xgetbv0() -> u64 {
    _xgetbv(0)
}
