//! The few libtorch switches that tch does not wrap, called through their
//! C++ symbols in `libtorch_cpu.so` (Itanium ABI: a non-virtual member
//! function takes `this` first).

use std::ffi::{c_char, c_int, c_void, CStr};

extern "C" {
    /// `at::Context& at::globalContext()`.
    #[link_name = "_ZN2at13globalContextEv"]
    fn at_global_context() -> *mut c_void;
    /// `void at::Context::setUserEnabledMkldnn(bool)`.
    #[link_name = "_ZN2at7Context20setUserEnabledMkldnnEb"]
    fn at_context_set_user_enabled_mkldnn(context: *mut c_void, enabled: bool);
    /// `bool at::Context::userEnabledMkldnn() const`.
    #[link_name = "_ZNK2at7Context17userEnabledMkldnnEv"]
    fn at_context_user_enabled_mkldnn(context: *const c_void) -> bool;
    /// MKL's C API (statically linked into libtorch).
    fn MKL_Get_Version_String(buffer: *mut c_char, len: c_int);
}

/// Lets ATen route convolutions to oneDNN (`true`, libtorch's default) or
/// keeps them on ATen's own im2col + BLAS path (`false`).
pub fn set_onednn_enabled(enabled: bool) {
    // SAFETY: globalContext() returns a reference to a static that lives as
    // long as the library; the setter writes one bool field of it.
    unsafe { at_context_set_user_enabled_mkldnn(at_global_context(), enabled) }
}

/// Whether ATen may route convolutions to oneDNN.
pub fn onednn_enabled() -> bool {
    // SAFETY: as in `set_onednn_enabled`; the getter only reads.
    unsafe { at_context_user_enabled_mkldnn(at_global_context()) }
}

/// MKL's version string, for example `Intel(R) oneAPI Math Kernel Library
/// Version 2024.2 ...`.
pub fn mkl_version() -> String {
    let mut buffer = [0 as c_char; 256];
    // SAFETY: MKL writes at most `len` bytes, NUL-terminated, into the buffer.
    unsafe { MKL_Get_Version_String(buffer.as_mut_ptr(), buffer.len() as c_int - 1) };
    // SAFETY: the last byte stays 0, so the buffer holds a NUL-terminated string.
    let text = unsafe { CStr::from_ptr(buffer.as_ptr()) };
    text.to_string_lossy().trim().to_string()
}

/// The version of the libtorch this binary was built against (its
/// `build-version` file, read at build time).
pub fn libtorch_version() -> &'static str {
    env!("KSEL_LIBTORCH_VERSION")
}
