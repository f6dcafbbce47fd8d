//! ACT's numerics: portable mode takes effect when the harness sets it, and
//! reproduces committed episodes bit for bit on every machine the project
//! lands on (issue 27). A red `golden_episodes_reproduce_bit_for_bit` on a
//! new machine is numerics drift: its message prints the fingerprint
//! difference. `KSEL_WRITE_GOLDEN=1` rewrites the golden file (after a
//! deliberate change of numerics; say why in the commit).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use host_harness::eval::schema::EvalDoc;
use host_harness::numerics::Fingerprint;
use serde::{Deserialize, Serialize};

const HARNESS: &str = env!("CARGO_BIN_EXE_host-harness");

/// The golden file.
fn golden_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/numerics_golden.json")
}

/// Seeds of the golden episodes: off the test (100000+) and validation
/// (200000+) ranges.
const GOLDEN_SEED: u64 = 900_000;

/// Per scene and kernel choice (`--act-kernels`): the policies whose episode
/// is pinned. Both scenes, plain, ensembled (fixed and selector) and
/// temporal-ensembling execution on oneDNN's kernels, the default and the
/// committed tables' numerics; plain and ensembled on ATen's, the numerics
/// of results/history/aten/.
const GOLDEN_RUNS: [(&str, &str, &str); 3] = [
    (
        "sim_transfer_cube_human",
        "onednn",
        "fixed_k100,adaptive_f32=weights/selector/sim_transfer_cube_human.f32.ksel,fixed_k10_te,temporal_ensemble",
    ),
    (
        "sim_insertion_scripted",
        "onednn",
        "fixed_k100,adaptive_te=weights/selector/sim_insertion_scripted.te.f32.ksel,fixed_k20_te,temporal_ensemble",
    ),
    ("sim_transfer_cube_human", "aten", "fixed_k100,fixed_k10_te"),
];

/// The kernel choice of episodes recorded before it existed.
fn aten() -> String {
    "aten".into()
}

/// One pinned episode.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct GoldenEpisode {
    task: String,
    /// `--act-kernels`.
    #[serde(default = "aten")]
    act_kernels: String,
    policy: String,
    seed: u64,
    targets_hash: u64,
    queries: usize,
    ks: Vec<u16>,
    success: bool,
}

/// The golden file.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Golden {
    /// What this file is.
    about: String,
    /// The numerics of the machine that wrote it (the default kernels).
    recorded_under: Fingerprint,
    episodes: Vec<GoldenEpisode>,
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Runs the golden evaluations in portable mode; returns the episodes and
/// the fingerprint the eval files on the default kernels recorded.
fn run_golden(scratch: &Path) -> (Vec<GoldenEpisode>, Fingerprint) {
    let mut episodes = Vec::new();
    let mut numerics = None;
    for (task, kernels, policies) in GOLDEN_RUNS {
        let out = scratch.join(format!("{task}-{kernels}")).join("eval.json");
        let status = Command::new(HARNESS)
            .current_dir(repo_root())
            .env_remove("KSEL_NUMERICS")
            .env_remove("KSEL_ACT_KERNELS")
            .args(["--numerics", "portable", "--act-kernels", kernels, "eval", "--task", task])
            .args(["--policies", policies, "--episodes", "1"])
            .args(["--seed-start", &GOLDEN_SEED.to_string()])
            .arg("--out")
            .arg(&out)
            .output()
            .expect("host-harness runs");
        assert!(status.status.success(), "eval failed: {}", String::from_utf8_lossy(&status.stderr));
        let doc = EvalDoc::load(&out).unwrap();
        for name in doc.ordered_policies() {
            let p = &doc.policies[name];
            if kernels == host_harness::act::kernels::ActKernels::default().name() {
                numerics = numerics.or_else(|| p.numerics.clone());
            }
            for e in &p.per_episode {
                episodes.push(GoldenEpisode {
                    task: task.to_string(),
                    act_kernels: kernels.to_string(),
                    policy: name.to_string(),
                    seed: e.seed,
                    targets_hash: e.targets_hash,
                    queries: e.queries,
                    ks: e.ks.clone(),
                    success: e.success,
                });
            }
        }
    }
    (episodes, numerics.expect("the eval files record their numerics"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hh-numerics-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn golden_episodes_reproduce_bit_for_bit() {
    let dir = scratch("golden");
    let (episodes, numerics) = run_golden(&dir);
    if std::env::var("KSEL_WRITE_GOLDEN").is_ok_and(|v| v == "1") {
        let golden = Golden {
            about: "Executed-target hashes of one episode per policy in portable numerics (seed 900000), written \
                    by `KSEL_WRITE_GOLDEN=1 cargo test --release -p host-harness --test numerics`; \
                    host-harness/tests/numerics.rs reproduces them on every machine."
                .into(),
            recorded_under: numerics,
            episodes,
        };
        std::fs::write(golden_path(), serde_json::to_string_pretty(&golden).unwrap() + "\n").unwrap();
        eprintln!("wrote {}", golden_path().display());
        return;
    }
    let golden: Golden = serde_json::from_str(&std::fs::read_to_string(golden_path()).unwrap()).unwrap();
    let key = |e: &GoldenEpisode| (e.task.clone(), e.act_kernels.clone(), e.policy.clone(), e.seed);
    let ours: BTreeMap<_, _> = episodes.iter().map(|e| (key(e), e)).collect();
    let mut drift = Vec::new();
    for want in &golden.episodes {
        match ours.get(&key(want)) {
            Some(got) if *got == want => {}
            Some(got) => drift.push(format!(
                "{} {} ({} kernels) seed {}: targets {:016x} (golden {:016x}), queries {} ({}), success {} ({})",
                want.task,
                want.policy,
                want.act_kernels,
                want.seed,
                got.targets_hash,
                want.targets_hash,
                got.queries,
                want.queries,
                got.success,
                want.success
            )),
            None => drift.push(format!(
                "{} {} ({} kernels) seed {}: not run",
                want.task, want.policy, want.act_kernels, want.seed
            )),
        }
    }
    assert_eq!(golden.episodes.len(), episodes.len(), "the golden file pins other episodes than the test runs");
    let why = golden.recorded_under.differences(&numerics);
    assert!(
        drift.is_empty(),
        "numerics drift: {} of {} golden episodes differ on this machine.\n{}\nfingerprint here: {}\nrecorded \
         under: {}\ndifferences: {}",
        drift.len(),
        golden.episodes.len(),
        drift.join("\n"),
        numerics.summary(),
        golden.recorded_under.summary(),
        if why.is_empty() {
            "none in the fingerprint (a kernel the probe does not cover)".into()
        } else {
            why.join("; ")
        }
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The label of every row in an eval file (one per file: tables refuse two).
fn committed_labels(file: &str) -> Vec<String> {
    let doc = EvalDoc::load(&repo_root().join(file)).unwrap();
    let mut labels: Vec<String> =
        doc.policies.values().filter_map(|p| p.numerics.as_ref()).map(Fingerprint::label).collect();
    labels.sort();
    labels.dedup();
    labels
}

#[test]
fn the_default_numerics_are_the_committed_tables_and_aten_keeps_its_label() {
    // A red here after a change of defaults or of the fingerprint's rule:
    // the committed rows would no longer pair with a fresh run.
    let default = fingerprint(&[], &[]).unwrap();
    assert_eq!(committed_labels("results/sim_transfer_cube_human/eval.json"), vec![default.label()]);
    let aten = fingerprint(&["--act-kernels", "aten"], &[]).unwrap();
    assert_eq!(committed_labels("results/history/aten/sim_transfer_cube_human/eval.json"), vec![aten.label()]);
    assert_ne!(default.label(), aten.label());
}

/// The fingerprint `host-harness [ARGS] numerics` prints, with extra
/// environment variables.
fn fingerprint(args: &[&str], env: &[(&str, &str)]) -> Result<Fingerprint, String> {
    let mut cmd = Command::new(HARNESS);
    cmd.env_remove("KSEL_NUMERICS").env_remove("KSEL_ACT_KERNELS").args(args).arg("numerics");
    for var in host_harness::numerics::DISPATCH_VARIABLES {
        cmd.env_remove(var);
    }
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().expect("host-harness runs");
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).to_string());
    }
    Ok(serde_json::from_slice(&out.stdout).expect("numerics prints a fingerprint"))
}

#[test]
fn portable_settings_take_effect_when_the_harness_sets_them() {
    let portable = fingerprint(&[], &[]).unwrap();
    assert_eq!(portable.mode.to_string(), "portable");
    assert_eq!(portable.threads, 1);
    // The same settings from the shell, in native mode: the same bits, so
    // setting them inside the process (before libtorch starts) works.
    let shell: Vec<(&str, &str)> = host_harness::numerics::PORTABLE_SETTINGS.to_vec();
    let from_shell = fingerprint(&["--numerics", "native", "--threads", "1"], &shell).unwrap();
    assert_eq!(from_shell.probe, portable.probe, "in-process settings differ from the same settings in the shell");
    // Without them libtorch picks this CPU's kernels, and other bits.
    let native = fingerprint(&["--numerics", "native", "--threads", "1"], &[]).unwrap();
    assert_ne!(native.probe, portable.probe, "portable settings changed nothing: are they read?");
    assert!(!portable.pairs_with(&native), "{:?}", portable.differences(&native));
}

#[test]
fn portable_mode_refuses_a_conflicting_dispatch_variable() {
    let err = fingerprint(&[], &[("ATEN_CPU_CAPABILITY", "default")]).unwrap_err();
    assert!(err.contains("ATEN_CPU_CAPABILITY=default is set") && err.contains("--numerics native"), "{err}");
    let err = fingerprint(&[], &[("MKL_ENABLE_INSTRUCTIONS", "AVX2")]).unwrap_err();
    assert!(err.contains("need it unset"), "{err}");
    let native = fingerprint(&["--numerics", "native"], &[("ATEN_CPU_CAPABILITY", "default")]).unwrap();
    assert_eq!(native.dispatch["ATEN_CPU_CAPABILITY"], "default");
    let err = fingerprint(&["--threads", "0"], &[]).unwrap_err();
    assert!(err.contains("invalid value '0' for '--threads <THREADS>'"), "{err}");
}
