//! Cross-crate tests: host vs no_std core, host vs the QEMU firmware. The
//! drivers they use live in `host_harness::hil`.
