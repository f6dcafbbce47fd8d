//! Every file setup downloads, pinned by version and sha256.

/// A pinned PyPI wheel.
#[derive(Clone, Copy)]
pub struct Wheel {
    /// Requirement passed to `pip download`.
    pub requirement: &'static str,
    /// The file pip must produce.
    pub file: &'static str,
    /// Its sha256.
    pub sha256: &'static str,
}

/// libtorch 2.13.0 (the CPU libraries are taken from the CUDA wheel).
pub const TORCH: Wheel = Wheel {
    requirement: "torch==2.13.0",
    file: "torch-2.13.0-cp311-cp311-manylinux_2_28_x86_64.whl",
    sha256: "60fcdcb2f3876e21146cb4524ef06397d727ca9ad5f020818547e25075fe3cb7",
};

/// libcudart.so.13, which libtorch_cpu.so links against.
pub const CUDA_RUNTIME: Wheel = Wheel {
    requirement: "nvidia-cuda-runtime==13.0.96",
    file: "nvidia_cuda_runtime-13.0.96-py3-none-manylinux2014_x86_64.manylinux_2_17_x86_64.whl",
    sha256: "7f82250d7782aa23b6cfe765ecc7db554bd3c2870c43f3d1821f1d18aebf0548",
};

/// libcupti.so.13, which libtorch_cpu.so links against.
pub const CUDA_CUPTI: Wheel = Wheel {
    requirement: "nvidia-cuda-cupti==13.0.85",
    file: "nvidia_cuda_cupti-13.0.85-py3-none-manylinux_2_25_x86_64.whl",
    sha256: "4eb01c08e859bf924d222250d2e8f8b8ff6d3db4721288cf35d14252a4d933c8",
};

/// libmujoco.so.3.17.0.
pub const MUJOCO: Wheel = Wheel {
    requirement: "mujoco==3.17.0",
    file: "mujoco-3.17.0-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl",
    sha256: "d66928d86a2d1b601bbaa4dc11db50214d17d5301bb8afd84721313b67ff0874",
};

/// The ALOHA MJCF scenes and vx300s meshes.
pub const GYM_ALOHA: Wheel = Wheel {
    requirement: "gym-aloha==0.1.5",
    file: "gym_aloha-0.1.5-py3-none-any.whl",
    sha256: "1794dd9a1146268a9b56f4a4931bcba69ca27714c2ac9ac146e471801bf0c7b3",
};

/// LeRobot, for `cargo xtask lerobot-fixtures` and `bench-peers`'s
/// lerobot-eval (its own venv: it needs Python >= 3.12 and torch < 2.12).
pub const LEROBOT: Wheel = Wheel {
    requirement: "lerobot==0.6.1",
    file: "lerobot-0.6.1-py3-none-any.whl",
    sha256: "1894516040c65f80a45bd9741f8174aae90ed5d93da0627ab4f1a85fd8d75e90",
};

/// Debian packages: the firmware toolchain, QEMU, Mesa EGL for offscreen
/// rendering, HDF5 for the datasets, a font for the plots, and ffmpeg for
/// the videos of LeRobot datasets (`import-dataset`).
pub const APT_PACKAGES: &[&str] = &[
    "rustc-web",
    "cargo-web",
    "rust-web-src",
    "lld-22",
    "gcc-arm-none-eabi",
    "qemu-system-arm",
    // qemu-x86_64 for `cargo xtask numerics-check` (other CPUs, emulated).
    "qemu-user",
    "libegl1",
    "libegl-mesa0",
    "libgl1-mesa-dri",
    "libhdf5-dev",
    "pkg-config",
    "fonts-dejavu-core",
    "ffmpeg",
];

/// The runtimes `cargo xtask bench-runtimes` races libtorch against, with
/// the one dependency they import (installed without dependencies).
pub const RUNTIME_WHEELS: [Wheel; 3] = [
    Wheel {
        requirement: "numpy==2.4.6",
        file: "numpy-2.4.6-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl",
        sha256: "89cd468399cfd2504718f0ba50e410dca55a170b61a02ad92bb18c8a65186e93",
    },
    Wheel {
        requirement: "onnxruntime==1.32.0",
        file: "onnxruntime-1.32.0-cp311-cp311-manylinux_2_28_x86_64.whl",
        sha256: "5a34fc4dfeb5a7b4a74c95dcba1e773d722abda720b474edf1b0c419dc6d163d",
    },
    OPENVINO,
];

/// OpenVINO's wheel: its runtime for the bench and, extracted into
/// `.deps/openvino` by setup, the libraries of ACT's OpenVINO backend
/// (`--act-kernels openvino`).
pub const OPENVINO: Wheel = Wheel {
    requirement: "openvino==2026.5.0",
    file: "openvino-2026.5.0-23836-cp311-cp311-manylinux_2_28_x86_64.whl",
    sha256: "8cd1463a43b83c481f22dbdb661da9d8e8d8a59435a0f37ce2e877c624671778",
};

/// The files of OpenVINO's wheel (under `openvino/libs/`) that ACT's backend
/// loads: the C API, the core, the ONNX reader, the CPU plugin and TBB.
pub const OPENVINO_LIBS: &[&str] = &[
    "libopenvino_c.so.2650",
    "libopenvino.so.2650",
    "libopenvino_onnx_frontend.so.2650",
    "libopenvino_intel_cpu_plugin.so",
    "libtbb.so.12",
    "libtbbmalloc.so.2",
    "libtbbbind_2_5.so.3",
    "libhwloc.so.15",
];

/// The Python package's build and test tools (`cargo xtask python`), in
/// `target/python-venv`, installed without dependencies: maturin builds the
/// wheel, numpy is the package's one dependency, pytest (with what it
/// imports) tests it, ruff lints it.
pub const PYTHON_WHEELS: [Wheel; 8] = [
    Wheel {
        requirement: "maturin==1.16.0",
        file: "maturin-1.16.0-py3-none-manylinux2010_x86_64.manylinux_2_12_x86_64.musllinux_1_1_x86_64.whl",
        sha256: "837db2f4d93d4899c3ac393fb3cc9eebf35b6002336e5d574f4a4fb6c49fe283",
    },
    RUNTIME_WHEELS[0],
    Wheel {
        requirement: "pytest==8.4.2",
        file: "pytest-8.4.2-py3-none-any.whl",
        sha256: "872f880de3fc3a5bdc88a11b39c9710c3497a547cfa9320bc3c5e62fbf272e79",
    },
    Wheel {
        requirement: "pluggy==1.7.0",
        file: "pluggy-1.7.0-py3-none-any.whl",
        sha256: "7dd7b0d8832ba3cb632c306926ded123429211b83641b35dc5c41ad2d34f9bec",
    },
    Wheel {
        requirement: "iniconfig==2.3.1",
        file: "iniconfig-2.3.1-py3-none-any.whl",
        sha256: "9121e2c1fdb355232495be3194c8dfe87ccc2d5dee45947b78e68f499790d7a7",
    },
    Wheel {
        requirement: "packaging==26.4",
        file: "packaging-26.4-py3-none-any.whl",
        sha256: "81383611a09c1bc0b08b76e0fd5829d7c6824c65b27a6aee339da133f4233ea2",
    },
    Wheel {
        requirement: "pygments==2.21.1",
        file: "pygments-2.21.1-py3-none-any.whl",
        sha256: "25abec17e464ad42ce80606a0f2f9d9097c59868e168ec41f28620c1d74f15e6",
    },
    Wheel {
        requirement: "ruff==0.17.8",
        file: "ruff-0.17.8-py3-none-manylinux2014_x86_64.manylinux_2_17_x86_64.whl",
        sha256: "c7bd5ecaa7d7546b337e0219be60a935b1bb9ef390fa337c7879b691bc022824",
    },
];
