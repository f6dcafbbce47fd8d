//! Embeds rpaths to the native libraries installed by `cargo xtask setup`, so the
//! built binaries and tests run without LD_LIBRARY_PATH.
fn main() {
    for var in ["LIBTORCH", "MUJOCO_DYNAMIC_LINK_DIR"] {
        println!("cargo:rerun-if-env-changed={var}");
        let Ok(dir) = std::env::var(var) else { continue };
        let lib = if var == "LIBTORCH" { format!("{dir}/lib") } else { dir };
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
    // The libtorch version, recorded in every result's numerics fingerprint.
    let version = std::env::var("LIBTORCH")
        .ok()
        .and_then(|dir| {
            let file = format!("{dir}/build-version");
            println!("cargo:rerun-if-changed={file}");
            std::fs::read_to_string(file).ok()
        })
        .map_or_else(|| "unknown".to_string(), |v| v.trim().to_string());
    println!("cargo:rustc-env=KSEL_LIBTORCH_VERSION={version}");
}
