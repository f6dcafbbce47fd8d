//! glibc malloc settings for libtorch's large, short-lived tensors.
//!
//! libtorch's CPU allocator takes every tensor from `malloc`. By default
//! glibc serves each block above its mmap threshold (32 MiB at most) with a
//! fresh `mmap` and unmaps it on `free`, and gives the top of the heap back to
//! the kernel once enough of it is free. Every such tensor then faults its
//! pages in again, each zeroed by the kernel: at the paper preset (480x640,
//! batch 8) the first ResNet stage alone makes 157 MB tensors, and one
//! PyTorch batch-8 inference took about 300 000 page faults here.
//!
//! [`retain_freed_memory`] turns both off (`M_MMAP_MAX = 0`,
//! `M_TRIM_THRESHOLD = -1`) and puts every thread on the one main heap
//! (`M_ARENA_MAX = 1`; other threads' heaps would still map blocks above
//! 64 MiB afresh): freed blocks stay in the heap and the next tensor of that
//! size reuses them. The process keeps its peak heap until it exits. Arithmetic is unchanged: evaluations give the same per-episode
//! target hashes with and without it.
//!
//! `HOST_HARNESS_MALLOC=system` keeps glibc's defaults (to measure the
//! difference).

use std::sync::OnceLock;

/// The environment variable that opts out.
pub const OPT_OUT_VAR: &str = "HOST_HARNESS_MALLOC";

/// What [`retain_freed_memory`] set, for reports.
static IN_FORCE: OnceLock<MallocPolicy> = OnceLock::new();

/// Which malloc policy the process runs with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MallocPolicy {
    /// glibc keeps freed memory for reuse (no mmap per block, no trimming).
    Retained,
    /// The C library's defaults (opted out, the calls failed, or not glibc).
    System,
}

/// Makes glibc keep freed memory for reuse (see the module docs), unless
/// `HOST_HARNESS_MALLOC=system`. Call it first thing in `main`, before
/// libtorch starts its threads. Returns the policy in force.
pub fn retain_freed_memory() -> MallocPolicy {
    *IN_FORCE.get_or_init(|| {
        if std::env::var(OPT_OUT_VAR).is_ok_and(|v| v == "system") {
            MallocPolicy::System
        } else {
            apply()
        }
    })
}

/// The policy in force: [`MallocPolicy::System`] unless
/// [`retain_freed_memory`] applied the other.
pub fn in_force() -> MallocPolicy {
    IN_FORCE.get().copied().unwrap_or(MallocPolicy::System)
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn apply() -> MallocPolicy {
    // SAFETY: mallopt only changes glibc's allocation parameters, and the
    // values are documented as valid (0 mmapped blocks, -1 disables
    // trimming, 1 arena).
    let ok = unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0) == 1
            && libc::mallopt(libc::M_TRIM_THRESHOLD, -1) == 1
            && libc::mallopt(libc::M_ARENA_MAX, 1) == 1
    };
    if ok {
        MallocPolicy::Retained
    } else {
        MallocPolicy::System
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn apply() -> MallocPolicy {
    MallocPolicy::System
}
