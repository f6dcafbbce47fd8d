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
