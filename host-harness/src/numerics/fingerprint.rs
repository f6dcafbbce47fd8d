//! The numerics fingerprint: what decides ACT's output bits in this process.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::Mode;

/// The CPU, as its CPUID instruction describes it (what libtorch's
/// dispatch sees, also under an emulator). Recorded to explain a
/// difference; compared only in native mode.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cpu {
    /// The vendor, for example `GenuineIntel` or `AuthenticAMD`.
    pub vendor: String,
    /// The brand string.
    pub model: String,
    /// The vector ISA extensions the kernels choose by, of [`ISA_FLAGS`].
    pub flags: Vec<String>,
}

/// The ISA extensions kept in [`Cpu::flags`]: (name, CPUID leaf, subleaf,
/// register 0..4 = eax ebx ecx edx, bit).
const ISA_FLAGS: [(&str, u32, u32, usize, u32); 16] = [
    ("sse4_2", 1, 0, 2, 20),
    ("fma", 1, 0, 2, 12),
    ("avx", 1, 0, 2, 28),
    ("f16c", 1, 0, 2, 29),
    ("avx2", 7, 0, 1, 5),
    ("avx512f", 7, 0, 1, 16),
    ("avx512dq", 7, 0, 1, 17),
    ("avx512bw", 7, 0, 1, 30),
    ("avx512vl", 7, 0, 1, 31),
    ("avx512_vnni", 7, 0, 2, 11),
    ("avx512_fp16", 7, 0, 3, 23),
    ("amx_bf16", 7, 0, 3, 22),
    ("amx_tile", 7, 0, 3, 24),
    ("amx_int8", 7, 0, 3, 25),
    ("avx_vnni", 7, 1, 0, 4),
    ("avx512_bf16", 7, 1, 0, 5),
];

impl Cpu {
    /// This machine's CPU.
    #[cfg(target_arch = "x86_64")]
    pub fn this() -> Self {
        use std::arch::x86_64::__cpuid_count;
        // Leaves above the maximum are skipped below (they would repeat the
        // highest leaf's values).
        let regs = |leaf: u32, sub: u32| {
            let r = __cpuid_count(leaf, sub);
            [r.eax, r.ebx, r.ecx, r.edx]
        };
        let text = |words: &[u32]| -> String {
            let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).filter(|&b| b != 0).collect();
            String::from_utf8_lossy(&bytes).trim().to_string()
        };
        let [max_leaf, b, c, d] = regs(0, 0);
        let vendor = text(&[b, d, c]);
        let max_extended = regs(0x8000_0000, 0)[0];
        let model = if max_extended >= 0x8000_0004 {
            text(&(0x8000_0002..=0x8000_0004).flat_map(|l| regs(l, 0)).collect::<Vec<u32>>())
        } else {
            String::new()
        };
        let flags = ISA_FLAGS
            .iter()
            .filter(|&&(_, leaf, sub, reg, bit)| leaf <= max_leaf && regs(leaf, sub)[reg] >> bit & 1 == 1)
            .map(|(name, ..)| name.to_string())
            .collect();
        Self { vendor, model, flags }
    }

    /// This machine's CPU (not x86-64: nothing to read).
    #[cfg(not(target_arch = "x86_64"))]
    pub fn this() -> Self {
        Self { vendor: std::env::consts::ARCH.into(), model: String::new(), flags: Vec::new() }
    }
}

/// What decides ACT's output bits in one process. Two results pair (share
/// one numerics) when [`Fingerprint::pairs_with`] says so.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fingerprint {
    /// Portable or native kernels.
    pub mode: Mode,
    /// libtorch's build version.
    pub libtorch: String,
    /// MKL's version string.
    pub mkl: String,
    /// libtorch intra-op threads.
    pub threads: i32,
    /// Every variable of [`DISPATCH_VARIABLES`] (`unset` where absent),
    /// `onednn` (`on` or `off`: whether ATen routes convolutions to oneDNN)
    /// and, when it is not ATen's, `act_kernels`: the [`super::ActKernels`]
    /// of ACT's inference-time linear layers and convolutions (absent: `aten`).
    pub dispatch: BTreeMap<String, String>,
    /// The probe network's output hash (`act::probe`).
    pub probe: String,
    /// The CPU.
    pub cpu: Cpu,
}

impl Fingerprint {
    /// True when the CPU decides the bits: native mode, or OpenVINO (which
    /// picks its instruction set itself).
    fn cpu_decides(&self) -> bool {
        self.mode == Mode::Native || self.dispatch.get("act_kernels").is_some_and(|k| k == "openvino")
    }

    /// The fields that differ between `self` and `other` that matter for
    /// pairing, as `field: ours vs theirs`; empty when the two pair. The CPU
    /// counts in native mode only: portable numerics are meant to give the
    /// same bits on any CPU, and the probe checks that they do.
    pub fn differences(&self, other: &Self) -> Vec<String> {
        let mut out = Vec::new();
        let mut field = |name: &str, a: String, b: String| {
            if a != b {
                out.push(format!("{name}: {a} vs {b}"));
            }
        };
        field("mode", self.mode.to_string(), other.mode.to_string());
        field("libtorch", self.libtorch.clone(), other.libtorch.clone());
        field("mkl", self.mkl.clone(), other.mkl.clone());
        field("threads", self.threads.to_string(), other.threads.to_string());
        let keys: std::collections::BTreeSet<&String> = self.dispatch.keys().chain(other.dispatch.keys()).collect();
        for key in keys {
            let get = |d: &BTreeMap<String, String>| d.get(key).cloned().unwrap_or_else(|| "absent".into());
            field(key, get(&self.dispatch), get(&other.dispatch));
        }
        field("probe", self.probe.clone(), other.probe.clone());
        if self.cpu_decides() || other.cpu_decides() {
            field("cpu", self.cpu.model.clone(), other.cpu.model.clone());
            field("cpu vendor", self.cpu.vendor.clone(), other.cpu.vendor.clone());
            field("cpu flags", self.cpu.flags.join(" "), other.cpu.flags.join(" "));
        }
        out
    }

    /// True when results under `self` and `other` are paired runs.
    pub fn pairs_with(&self, other: &Self) -> bool {
        self.differences(other).is_empty()
    }

    /// A short name for tables: the mode and 8 hex digits of a hash of the
    /// fields that pair (two fingerprints that pair have the same label).
    pub fn label(&self) -> String {
        let mut key = format!("{}|{}|{}|{}|{}", self.mode, self.libtorch, self.mkl, self.threads, self.probe);
        for (k, v) in &self.dispatch {
            key.push_str(&format!("|{k}={v}"));
        }
        if self.cpu_decides() {
            key.push_str(&format!("|{}|{}|{}", self.cpu.vendor, self.cpu.model, self.cpu.flags.join(" ")));
        }
        let h = fnv1a(key.bytes());
        format!("{}-{:08x}", self.mode, h as u32)
    }

    /// One line for people: mode, threads, ACT's kernels, probe, CPU.
    pub fn summary(&self) -> String {
        let kernels = match (self.dispatch.get("act_kernels"), self.dispatch.get("openvino")) {
            (Some(k), Some(version)) => format!(", ACT on {k} {version}"),
            (Some(k), None) => format!(", ACT on {k}"),
            (None, _) => String::new(),
        };
        format!(
            "{} numerics ({}), libtorch {}, {} thread(s), oneDNN {}{kernels}, probe {}, CPU {} ({})",
            self.mode,
            self.label(),
            self.libtorch,
            self.threads,
            self.dispatch.get("onednn").map_or("?", String::as_str),
            self.probe,
            self.cpu.model,
            self.cpu.flags.join(" ")
        )
    }
}

/// FNV-1a (64-bit) over `bytes`: the hash of fingerprint labels and of the
/// probe's output bits.
pub fn fnv1a(bytes: impl IntoIterator<Item = u8>) -> u64 {
    bytes.into_iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(mode: Mode) -> Fingerprint {
        Fingerprint {
            mode,
            libtorch: "2.13.0+cu130".into(),
            mkl: "MKL 2024".into(),
            threads: 1,
            dispatch: BTreeMap::from([("MKL_CBWR".into(), "AVX2,STRICT".into()), ("onednn".into(), "off".into())]),
            probe: "0123456789abcdef".into(),
            cpu: Cpu { vendor: "AuthenticAMD".into(), model: "AMD EPYC".into(), flags: vec!["avx2".into()] },
        }
    }

    #[test]
    fn portable_fingerprints_pair_across_cpus_native_ones_do_not() {
        let (a, mut b) = (sample(Mode::Portable), sample(Mode::Portable));
        b.cpu = Cpu { vendor: "GenuineIntel".into(), model: "Xeon".into(), flags: vec!["avx512f".into()] };
        assert!(a.pairs_with(&b));
        assert_eq!(a.label(), b.label());
        let (c, mut d) = (sample(Mode::Native), sample(Mode::Native));
        d.cpu = b.cpu.clone();
        assert_eq!(c.differences(&d).len(), 3, "{:?}", c.differences(&d));
        assert_ne!(c.label(), d.label());
    }

    #[test]
    fn openvino_fingerprints_pair_only_on_the_same_cpu() {
        let mut a = sample(Mode::Portable);
        a.dispatch.insert("act_kernels".into(), "openvino".into());
        let mut b = a.clone();
        assert!(a.pairs_with(&b));
        b.cpu.flags.push("avx512f".into());
        assert!(!a.pairs_with(&b), "OpenVINO picks its ISA from the CPU");
        assert_ne!(a.label(), b.label());
        let mut onednn = sample(Mode::Portable);
        onednn.dispatch.insert("act_kernels".into(), "onednn".into());
        let mut other_cpu = onednn.clone();
        other_cpu.cpu.flags.push("avx512f".into());
        assert!(onednn.pairs_with(&other_cpu), "portable oneDNN is capped at AVX2");
    }

    #[test]
    fn every_field_that_pairs_is_compared() {
        let a = sample(Mode::Portable);
        let edits: [(&str, fn(&mut Fingerprint)); 6] = [
            ("threads", |f| f.threads = 2),
            ("probe", |f| f.probe = "ffffffffffffffff".into()),
            ("MKL_CBWR", |f| {
                f.dispatch.insert("MKL_CBWR".into(), "unset".into());
            }),
            ("libtorch", |f| f.libtorch = "2.14.0".into()),
            ("mkl", |f| f.mkl = "other".into()),
            ("mode", |f| f.mode = Mode::Native),
        ];
        for (name, edit) in edits {
            let mut b = a.clone();
            edit(&mut b);
            let diff = a.differences(&b);
            assert!(diff.iter().any(|d| d.starts_with(name)), "{name}: {diff:?}");
            assert_ne!(a.label(), b.label(), "{name}");
        }
    }
}
