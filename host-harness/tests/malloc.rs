//! `malloc::retain_freed_memory`: a freed large block comes back without
//! page faults (glibc's default unmaps it and faults it in again).

use host_harness::malloc::{retain_freed_memory, MallocPolicy};

/// Minor page faults of this process so far.
fn minor_faults() -> i64 {
    // SAFETY: getrusage writes into the zeroed struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    assert_eq!(unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) }, 0);
    usage.ru_minflt
}

#[test]
fn freed_large_blocks_are_reused_without_page_faults() {
    assert_eq!(retain_freed_memory(), MallocPolicy::Retained);
    const LEN: usize = 64 << 20; // above glibc's largest mmap threshold (32 MiB)
                                 // A fresh thread: this one took its own heap before the call.
    let faults = std::thread::spawn(|| {
        let fill = || std::hint::black_box(vec![1u8; LEN]);
        drop(fill()); // grows the heap once
        let before = minor_faults();
        for _ in 0..3 {
            drop(fill());
        }
        minor_faults() - before
    })
    .join()
    .expect("the allocating thread");
    // glibc's defaults fault every 4 KiB page in again: 3 * 16384.
    assert!(faults < 1000, "{faults} page faults for 3 reused 64 MiB blocks");
}
