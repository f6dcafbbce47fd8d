//! A new policy is one file plus one registry line: this file is that one
//! file, for a rule of its own (`half_k<N>`: the first N/2 actions of every
//! chunk), and `Registry::shipped().with(FAMILY)` is that one line. The rule
//! then parses, builds and runs through the one episode loop like every
//! shipped policy, and equals the shipped rule it mirrors bit for bit.
//!
//! The second half checks that the generated policy lists are current: the
//! policy table in docs/commands.md and `eval --help`.

use std::any::Any;
use std::sync::Arc;

use anyhow::Result;
use host_harness::act::config::Preset;
use host_harness::act::policy::{ActPolicy, Normalization};
use host_harness::execution::ChunkStream;
use host_harness::policy::chunk_loop::{ChunkRunner, Looped};
use host_harness::policy::name::{count, within_chunk, Decay, PolicyRule, Traits};
use host_harness::policy::registry::{Family, Registry};
use host_harness::policy::{run_episode, Policy, Setup, Strategy};
use host_harness::sim::env::{AlohaEnv, EarlyTermination, EnvConfig, RenderSettings};
use host_harness::sim::task::Task;
use selector_core::Execution;

// ---- The one file: a rule, its traits, its runner, its family. ----

/// `half_k<N>`: the first N/2 actions of every chunk, plain.
#[derive(Debug)]
struct HalfK(usize);

const HALF_K: Family = Family {
    pattern: "half_k<N>",
    takes_file: false,
    summary: "the first N/2 actions of every chunk",
    parse: |name| {
        let n = name.strip_prefix("half_k")?;
        Some(count(name, n, "half_k<N>").map(|n| Arc::new(HalfK(n)) as Arc<dyn PolicyRule>))
    },
};

impl PolicyRule for HalfK {
    fn traits(&self) -> Traits {
        Traits {
            execution: Execution::Plain,
            fixed_k: Some(self.0 / 2),
            chooses_k: false,
            selector: None,
            decay: Decay::None,
            on_mcu: false,
        }
    }

    fn check(&self, chunk_len: usize) -> Result<()> {
        within_chunk("N/2", self.0 / 2, chunk_len)
    }

    fn build(&self, setup: &Setup<'_>) -> Result<Box<dyn Strategy>> {
        self.check(setup.chunk_len)?;
        let k = self.0 / 2;
        let runner = ChunkRunner::new(ChunkStream::exact(Execution::Plain, setup.ensemble_m)?);
        Ok(Box::new(Looped::new(runner, false, move |_| Ok(k))))
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

// ---- The tests. ----

fn setup() -> (ActPolicy, AlohaEnv) {
    tch::manual_seed(11);
    let preset = Preset::load("smoke").unwrap();
    let policy = ActPolicy::new(&preset.model, Normalization::identity(), tch::Device::Cpu).unwrap();
    let render = RenderSettings::plain(preset.model.image_height as usize, preset.model.image_width as usize);
    let config = EnvConfig { episode_len: 120, early_termination: EarlyTermination::Never, render };
    (policy, AlohaEnv::new(Task::TransferCube, config).unwrap())
}

#[test]
fn a_new_rule_is_one_file_and_one_registry_line() {
    let registry = Registry::shipped().with(HALF_K);
    let half = registry.parse("half_k60").unwrap();
    assert_eq!(half.traits().fixed_k, Some(30));
    assert!(half.params::<HalfK>().is_some());
    // Malformed names of the new family are its own refusals; the shipped
    // registry does not know it, and says which names it does know.
    assert!(registry.parse("half_kx").unwrap_err().to_string().contains("expected half_k<N>"));
    assert!(Policy::parse("half_k60").unwrap_err().to_string().contains("unknown policy"));
    assert!(registry.help().contains("half_k<N>") && registry.markdown_table().contains("`half_k<N>`"));

    // It runs through the one loop, and is `fixed_k30` bit for bit.
    let (act, mut env) = setup();
    let rules = Setup::rules(100, 0.01);
    let mut ours = half.build(&rules).unwrap();
    let mut shipped = Policy::parse("fixed_k30").unwrap().build(&rules).unwrap();
    let a = run_episode(&act, &mut env, 7, &mut ours).unwrap();
    let b = run_episode(&act, &mut env, 7, &mut shipped).unwrap();
    assert_eq!(a, b);
    assert_eq!(a.ks, vec![30; 4]);
    let err = registry.parse("half_k400").unwrap().build(&rules).err().unwrap().to_string();
    assert!(err.contains("N/2 = 200 is longer than ACT's chunk"), "{err}");
}

/// The policy table in docs/commands.md is the registry's, between its
/// markers. `KSEL_WRITE_DOCS=1` rewrites it.
#[test]
fn the_policy_table_in_the_docs_is_the_registrys() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/commands.md");
    let text = std::fs::read_to_string(&path).unwrap();
    let (begin, end) = ("<!-- policies:begin -->\n", "<!-- policies:end -->");
    let (Some(a), Some(b)) = (text.find(begin), text.find(end)) else {
        panic!("{} has no {begin:?} ... {end:?} markers", path.display())
    };
    let generated = Registry::shipped().markdown_table();
    if std::env::var_os("KSEL_WRITE_DOCS").is_some() {
        std::fs::write(&path, format!("{}{generated}{}", &text[..a + begin.len()], &text[b..])).unwrap();
        return;
    }
    assert_eq!(
        &text[a + begin.len()..b],
        generated,
        "docs/commands.md's policy table is not the registry's; rerun this test with KSEL_WRITE_DOCS=1"
    );
}

/// `eval --help` lists every family of the registry.
#[test]
fn eval_help_lists_every_family() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_host-harness")).args(["eval", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    for family in Registry::shipped().families() {
        assert!(help.contains(family.pattern), "eval --help lacks {}:\n{help}", family.pattern);
    }
}

#[test]
fn one_policy_has_one_spelling() {
    for (name, want) in [
        ("fixed_k050", "write N \"050\" as 50"),
        ("fixed_k+50_te", "as 50"),
        ("gripper_cut_3e-2", "write the threshold \"3e-2\" as 0.03"),
        ("gripper_cut_0.030", "as 0.03"),
        ("stale_cut_0.10_k100", "as 0.1"),
    ] {
        let err = format!("{:#}", Policy::parse(name).unwrap_err());
        assert!(err.contains(want), "{name}: expected {want:?} in: {err}");
    }
    for name in ["fixed_k50", "gripper_cut_0.03", "stale_cut_0.1_k100_te", "speed_cut_0.0005"] {
        assert_eq!(Policy::parse(name).unwrap().name(), name);
    }
}
