//! The registry: every policy family, one line each. A new policy is one
//! file under [`super::strategies`] plus one line in [`SHIPPED`]; the
//! command line's policy list (`eval --help`) and the policy table in
//! docs/commands.md are generated from it.

use std::borrow::Cow;
use std::sync::Arc;

use anyhow::{bail, Result};

use super::name::{Policy, PolicyRule};
use super::strategies::{
    fixed, gripper_cut, lerobot_async, oracle, selector, speed_cut, stale, temporal_ensemble, uncertainty_cut,
};

/// One policy family: how its names read, and what it is.
#[derive(Clone, Copy)]
pub struct Family {
    /// Its names, as the help shows them (`fixed_k<N>[_te]`).
    pub pattern: &'static str,
    /// Whether its policies take a file (`NAME=FILE`).
    pub takes_file: bool,
    /// What it does, in one line.
    pub summary: &'static str,
    /// Reads `name`: `None` when the name is not this family's, an error
    /// when it is but malformed.
    pub parse: fn(&str) -> Option<Result<Arc<dyn PolicyRule>>>,
}

/// The shipped families, in the order the help lists them. Their name
/// prefixes are disjoint, so a name belongs to one family at most.
pub const SHIPPED: &[Family] = &[
    fixed::FAMILY,
    temporal_ensemble::FAMILY,
    speed_cut::FAMILY,
    gripper_cut::FAMILY,
    uncertainty_cut::FAMILY,
    lerobot_async::FAMILY,
    stale::FAMILY,
    stale::MCU_FAMILY,
    selector::FAMILY,
    selector::MCU_FAMILY,
    oracle::FAMILY,
];

/// The families a name is read against.
#[derive(Clone)]
pub struct Registry {
    families: Cow<'static, [Family]>,
}

impl Registry {
    /// The shipped families.
    pub fn shipped() -> Self {
        Registry { families: Cow::Borrowed(SHIPPED) }
    }

    /// These families and `family` (a user's own rule, or a test's).
    pub fn with(mut self, family: Family) -> Self {
        self.families.to_mut().push(family);
        self
    }

    /// The families, in help order.
    pub fn families(&self) -> &[Family] {
        &self.families
    }

    /// The policy `name` stands for.
    ///
    /// # Errors
    /// What is wrong with a name of a known family; for any other name,
    /// the names that exist.
    pub fn parse(&self, name: &str) -> Result<Policy> {
        for family in self.families.iter() {
            if let Some(rule) = (family.parse)(name) {
                return Ok(Policy::new(name, rule?));
            }
        }
        let names: Vec<&str> = self.families.iter().map(|f| f.pattern).collect();
        bail!("unknown policy {name:?}: use {}", names.join(", "))
    }

    /// The policy list of `eval --help`: one family a line.
    pub fn help(&self) -> String {
        let width = self.families.iter().map(|f| usage(f).len()).max().unwrap_or(0);
        self.families.iter().map(|f| format!("  {:width$}  {}\n", usage(f), f.summary)).collect()
    }

    /// The policy table of docs/commands.md.
    pub fn markdown_table(&self) -> String {
        let mut table = String::from("| policy | what it does |\n|---|---|\n");
        for f in self.families.iter() {
            table.push_str(&format!("| `{}` | {} |\n", usage(f), f.summary));
        }
        table
    }
}

/// A family's names as `--policies` takes them.
fn usage(family: &Family) -> String {
    if family.takes_file {
        format!("{}=FILE", family.pattern)
    } else {
        family.pattern.to_string()
    }
}

#[cfg(test)]
mod tests {
    use selector_core::Execution;

    use super::*;
    use crate::policy::name::{Numbers, SelectorSite};
    use crate::policy::strategies::fixed::Fixed;
    use crate::policy::strategies::oracle::Oracle;
    use crate::policy::strategies::selector::{renamed, Selector};
    use crate::policy::strategies::speed_cut::SpeedCut;
    use crate::policy::strategies::stale::StaleCut;
    use crate::policy::strategies::temporal_ensemble::TemporalEnsemble;
    use crate::policy::strategies::uncertainty_cut::UncertaintyCut;
    use crate::policy::strategies::CutParams;

    fn params<T: Clone + 'static>(name: &str) -> T {
        let policy = Policy::parse(name).unwrap_or_else(|e| panic!("{name}: {e:#}"));
        policy.params::<T>().unwrap_or_else(|| panic!("{name} is read as {policy:?}")).clone()
    }

    fn selector(numbers: Numbers, site: SelectorSite, execution: Execution, stale: Option<f32>) -> Selector {
        Selector { numbers, site, execution, stale }
    }

    #[test]
    fn every_committed_policy_name_reads_as_its_family() {
        let (plain, te) = (Execution::Plain, Execution::Ensembled);
        let (host, mcu) = (SelectorSite::Host, SelectorSite::Mcu);
        assert_eq!(params::<Fixed>("fixed_k100"), Fixed { k: 100, execution: plain });
        assert_eq!(params::<Fixed>("fixed_k10_te"), Fixed { k: 10, execution: te });
        assert_eq!(params::<SpeedCut>("speed_cut_0.05_te"), SpeedCut(CutParams { threshold: 0.05, execution: te }));
        assert_eq!(
            params::<UncertaintyCut>("uncertainty_cut_2"),
            UncertaintyCut(CutParams { threshold: 2.0, execution: plain })
        );
        assert_eq!(params::<Selector>("adaptive_mcu_te"), selector(Numbers::F32, mcu, te, None));
        assert_eq!(params::<Selector>("adaptive_te_q8_chunk"), selector(Numbers::Q8, host, te, None));
        assert_eq!(params::<TemporalEnsemble>("temporal_ensemble"), TemporalEnsemble);
        assert_eq!(params::<Oracle>("oracle_k50_te"), Oracle::with_base(50));
        assert_eq!(
            params::<StaleCut>("stale_cut_0.05_k50_te"),
            StaleCut { threshold: 0.05, k: 50, execution: te, site: host }
        );
        assert_eq!(
            params::<StaleCut>("stale_mcu_cut_0.2_k70_te"),
            StaleCut { threshold: 0.2, k: 70, execution: te, site: mcu }
        );
        assert_eq!(
            params::<StaleCut>("stale_cut_1_k100"),
            StaleCut { threshold: 1.0, k: 100, execution: plain, site: host }
        );
        assert_eq!(params::<Selector>("adaptive_te_stale_0.2"), selector(Numbers::F32, host, te, Some(0.2)));
        assert_eq!(
            params::<Selector>("adaptive_te_distill_b0.5_stale_0.2"),
            selector(Numbers::F32, host, te, Some(0.2))
        );
        assert_eq!(params::<Selector>("adaptive_te_distill_b0.5"), selector(Numbers::F32, host, te, None));
        assert_eq!(params::<Selector>("adaptive_mcu_te_stale_0.1"), selector(Numbers::F32, mcu, te, Some(0.1)));
        assert_eq!(params::<Selector>("adaptive_f32_ent_coef_0.01"), selector(Numbers::F32, host, plain, None));
        assert_eq!(params::<Selector>("adaptive_mcu_q8"), selector(Numbers::Q8, mcu, plain, None));
        assert_eq!(params::<Selector>("adaptive_mcu_with_k1"), selector(Numbers::F32, mcu, plain, None));
    }

    #[test]
    fn malformed_names_say_what_is_wrong() {
        for (bad, why) in [
            ("stale_cut_0.05", "expected stale_cut_<x>_k<N>[_te]"),
            ("stale_cut_x_k50", "not a number"),
            ("stale_cut_0.1_k0_te", "at least 1"),
            ("stale_cut_-1_k50", "finite number >= 0"),
            ("stale_cut_nan_k5", "finite number >= 0"),
            ("oracle_k50", "expected oracle_k<N>_te"),
            ("oracle_k0_te", "at least 1"),
            ("oracle_kx_te", "N a number"),
            ("oracle_k_te", "N a number"),
            ("adaptive_te_distill_stale_x", "not a number"),
            ("adaptive_te_stale_x", "not a number"),
            ("adaptive_te_stale_-1", "finite number >= 0"),
            ("adaptive_f32_stale_nan", "finite number >= 0"),
            ("adaptive_te_stale_", "not a number"),
            ("fixed_k", "N a number"),
            ("fixed_k0", "at least 1"),
            ("fixed_kx", "N a number"),
            ("fixed_k10_", "N a number"),
            ("speed_cut_", "not a number"),
            ("speed_cut_x", "not a number"),
            ("gripper_cut_-1", "finite number >= 0"),
            ("uncertainty_cut_nan", "finite number >= 0"),
            ("adaptive", "unknown policy"),
            ("adaptive_f32_", "unknown policy"),
            ("adaptive_f32x", "unknown policy"),
            ("vanilla", "unknown policy"),
            ("", "unknown policy"),
        ] {
            let err = match Policy::parse(bad) {
                Ok(p) => panic!("{bad:?} must be refused, was read as {p:?}"),
                Err(e) => format!("{e:#}"),
            };
            assert!(err.contains(why), "{bad:?}: {err}");
        }
        let err = Policy::parse("vanilla").unwrap_err().to_string();
        for family in SHIPPED {
            assert!(err.contains(family.pattern), "the refusal lists {}: {err}", family.pattern);
        }
    }

    #[test]
    fn firmware_names_keep_their_labels() {
        let mcu = |name: &str| Policy::parse(name).unwrap().on_mcu().unwrap().name().to_string();
        assert_eq!(mcu("adaptive_f32"), "adaptive_mcu");
        assert_eq!(mcu("adaptive_q8_with_k1"), "adaptive_mcu_q8_with_k1");
        assert_eq!(mcu("fixed_k100"), "fixed_k100");
        assert_eq!(mcu("stale_cut_0.2_k50_te"), "stale_mcu_cut_0.2_k50_te");
        assert_eq!(mcu("adaptive_te"), "adaptive_mcu_te");
        assert_eq!(mcu("adaptive_te_q8_chunk"), "adaptive_mcu_te_q8_chunk");
        assert_eq!(mcu("adaptive_te_stale_0.1"), "adaptive_mcu_te_stale_0.1");
        assert_eq!(mcu("adaptive_te_distill_stale_0.2"), "adaptive_mcu_te_distill_stale_0.2");
        assert_eq!(mcu("adaptive_mcu_te"), "adaptive_mcu_te");
        assert_eq!(renamed("adaptive_f32_x", Numbers::Q8, Execution::Ensembled), "adaptive_te_q8_x");
        assert_eq!(renamed("adaptive_mcu_te", Numbers::F32, Execution::Plain), "adaptive_mcu");
    }

    #[test]
    fn traits_say_what_each_family_is() {
        let t = |name: &str| Policy::parse(name).unwrap().traits();
        assert_eq!(t("fixed_k50_te").fixed_k, Some(50));
        assert_eq!(t("fixed_k50_te").execution, Execution::Ensembled);
        assert_eq!(t("fixed_k50").execution, Execution::Plain);
        for chooser in ["adaptive_f32", "adaptive_mcu_te", "stale_cut_0.2_k70_te", "oracle_k50_te"] {
            assert!(t(chooser).chooses_k, "{chooser}");
            assert_eq!(t(chooser).fixed_k, None, "{chooser}");
        }
        for rule in ["fixed_k30", "temporal_ensemble", "speed_cut_0.1", "gripper_cut_0.03_te"] {
            assert!(!t(rule).chooses_k, "{rule}");
        }
        assert!(t("adaptive_te").selector.is_some() && t("adaptive_q8").selector.is_some());
        assert!(t("stale_mcu_cut_0.2_k70").selector.is_none());
        assert_eq!(t("temporal_ensemble").execution, Execution::Ensembled);
        assert_eq!(t("oracle_k50_te").execution, Execution::Ensembled);
    }
}
