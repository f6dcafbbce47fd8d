//! Embeds rpaths to the native libraries installed by `cargo xtask setup`, so the
//! built binaries and tests run without LD_LIBRARY_PATH.
fn main() {
    for var in ["LIBTORCH", "MUJOCO_DYNAMIC_LINK_DIR"] {
        println!("cargo:rerun-if-env-changed={var}");
        let Ok(dir) = std::env::var(var) else { continue };
        let lib = if var == "LIBTORCH" { format!("{dir}/lib") } else { dir };
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
