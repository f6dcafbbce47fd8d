//! Prints the numerics probe hash under the dispatch variables of the
//! environment, with oneDNN off when `PROBE_ONEDNN=off`: for choosing
//! portable mode's settings (run it under `qemu-x86_64 -cpu MODEL` to see
//! another CPU's bits).
fn main() {
    if std::env::var("PROBE_ONEDNN").is_ok_and(|v| v == "off") {
        host_harness::numerics::libtorch::set_onednn_enabled(false);
    }
    tch::set_num_threads(1);
    println!("{}", host_harness::act::probe::probe_hash(host_harness::act::kernels::ActKernels::DEFAULT));
}
