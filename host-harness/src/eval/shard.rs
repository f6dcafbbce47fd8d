//! Evaluation shards: N processes share the seeds of one evaluation, each
//! writing its own file, and [`merge_shards`] combines the files. No file
//! is shared and no lock is taken, so shards may run on any machines that
//! see the output folder (NFS included).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{ensure, Context, Result};

use guarded_io::Output;

use super::schema::{numerics_differences, EvalDoc, PolicyIdentity};
use super::summary::PolicySummary;
use crate::numerics::Cpu;

/// One of N processes sharing an evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This process's index, below `count`.
    pub index: usize,
    /// Number of processes.
    pub count: usize,
}

impl Shard {
    /// Parses `I/N` with I < N.
    ///
    /// # Errors
    /// Says what is wrong with `text`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let (i, n) = text.split_once('/').ok_or_else(|| format!("expected I/N, got {text:?}"))?;
        let index: usize = i.trim().parse().map_err(|_| format!("bad shard index {i:?}"))?;
        let count: usize = n.trim().parse().map_err(|_| format!("bad shard count {n:?}"))?;
        if count == 0 || index >= count {
            return Err(format!("shard {index}/{count}: the index must be below the count"));
        }
        Ok(Self { index, count })
    }

    /// True when episode `i` belongs to this shard.
    pub fn owns(self, i: usize) -> bool {
        i % self.count == self.index
    }

    /// The file this shard writes, beside `out`: `eval.json` gives
    /// `eval.shard-I-of-N.json`.
    pub fn file(self, out: &Path) -> PathBuf {
        let stem = out.file_stem().map_or("eval".into(), |s| s.to_string_lossy().to_string());
        out.with_file_name(format!("{stem}.shard-{}-of-{}.json", self.index, self.count))
    }
}

/// Checks that `shards` are the whole of one evaluation: one task, first
/// seed, count and policy set, each index once. Returns the shard info and
/// the policy names.
fn check_shards(shards: &[(PathBuf, EvalDoc)]) -> Result<(super::schema::ShardInfo, BTreeSet<&String>)> {
    let (first_path, first) = &shards[0];
    let info =
        first.shard.with_context(|| format!("{} is not a shard file (no `shard` field)", first_path.display()))?;
    let names: BTreeSet<&String> = first.policies.keys().collect();
    let mut indices = BTreeSet::new();
    for (path, doc) in shards {
        let s = doc.shard.with_context(|| format!("{} is not a shard file (no `shard` field)", path.display()))?;
        ensure!(
            doc.task == first.task,
            "{} holds task {}, {} holds {}",
            path.display(),
            doc.task,
            first_path.display(),
            first.task
        );
        ensure!(
            doc.seed_start == first.seed_start,
            "{} starts at seed {}, {} at {}",
            path.display(),
            doc.seed_start,
            first_path.display(),
            first.seed_start
        );
        ensure!(
            (s.count, s.episodes) == (info.count, info.episodes),
            "{} is shard {}/{} of {} episodes, {} is of {}/{} of {}",
            path.display(),
            s.index,
            s.count,
            s.episodes,
            first_path.display(),
            info.index,
            info.count,
            info.episodes
        );
        ensure!(indices.insert(s.index), "shard {}/{} is given twice ({})", s.index, s.count, path.display());
        let these: BTreeSet<&String> = doc.policies.keys().collect();
        ensure!(
            these == names,
            "{} holds policies {these:?}, {} holds {names:?}",
            path.display(),
            first_path.display()
        );
    }
    let missing: Vec<usize> = (0..info.count).filter(|i| !indices.contains(i)).collect();
    ensure!(missing.is_empty(), "shards {missing:?} of {} are missing", info.count);
    Ok((info, names))
}

/// What `merge` may do beyond adding new policies to a file of one ACT
/// and one numerics fingerprint.
#[derive(Debug, Clone, Copy, Default)]
pub struct MergeAllows {
    /// Replace policies `out` already holds.
    pub replace: bool,
    /// Pair policies recorded under other numerics (the file is marked).
    pub mixed_numerics: bool,
    /// Put policies of another ACT in the file (the file is marked).
    pub mixed_acts: bool,
}

/// The document `merge` adds the shards to: what `output` holds (of the
/// shards' task, first seed and ACT, unless `allow_mixed_acts`), or a new one.
fn merge_target(
    output: &Output,
    first: &EvalDoc,
    names: &BTreeSet<&String>,
    allow_mixed_acts: bool,
) -> Result<EvalDoc> {
    let out = output.path();
    let mut target = if output.existed() { EvalDoc::load(out)? } else { EvalDoc::new(&first.task, first.seed_start) };
    ensure!(
        target.task == first.task,
        "{} holds task {}, the shards task {}; merge into another --out",
        out.display(),
        target.task,
        first.task
    );
    ensure!(
        target.seed_start == first.seed_start,
        "{} was evaluated from seed {}, the shards from seed {}: their episodes would not pair. Merge into another \
         --out",
        out.display(),
        target.seed_start,
        first.seed_start
    );
    ensure!(target.shard.is_none(), "{} is itself a shard file", out.display());
    let act = first.policies.values().find_map(|p| p.act_sha256.as_deref());
    let conflicts = target.act_conflicts(act, &names.iter().map(|n| n.as_str()).collect());
    ensure!(
        conflicts.is_empty() || allow_mixed_acts,
        "{} holds policies of another ACT than the shards' ({}): {}; merge into another --out, or pass \
         --allow-mixed-acts to put them together on purpose",
        out.display(),
        act.unwrap_or("unrecorded"),
        conflicts.join(", ")
    );
    target.mixed_acts |= !conflicts.is_empty();
    Ok(target)
}

/// Combines shard files into one evaluation and merges it into `out`.
///
/// # Errors
/// Shards of other tasks, first seeds, counts or policies; a shard missing
/// or given twice; seeds that overlap or are missing; weight hashes that
/// differ; numerics that do not pair (between shards, or with the policies
/// `out` keeps) without `allow_mixed_numerics`; or `out` already holding one
/// of the policies without `replace`.
pub fn merge_shards(shard_files: &[PathBuf], out: &Path, allow: MergeAllows) -> Result<EvalDoc> {
    let MergeAllows { replace, mixed_numerics: allow_mixed_numerics, mixed_acts: allow_mixed_acts } = allow;
    ensure!(!shard_files.is_empty(), "merge needs at least one shard file");
    // The destination is checked (and locked) before any shard is read.
    let output = Output::file(out).continues().replace(replace).open()?;
    let out = output.path();
    let shards: Vec<(PathBuf, EvalDoc)> =
        shard_files.iter().map(|p| Ok((p.clone(), EvalDoc::load(p)?))).collect::<Result<_>>()?;
    let (info, names) = check_shards(&shards)?;
    let (first_path, first) = &shards[0];

    let mut target = merge_target(&output, first, &names, allow_mixed_acts)?;
    let mut mixed = shards.iter().any(|(_, doc)| doc.mixed_numerics);
    let merged: BTreeSet<&str> = names.iter().map(|n| n.as_str()).collect();
    for name in &names {
        let numerics = first.policies[*name].numerics.as_ref();
        let conflicts = target.numerics_conflicts(numerics, &merged);
        ensure!(
            conflicts.is_empty() || allow_mixed_numerics,
            "{} holds policies recorded under other numerics than the shards' policy {name}: {}; merge into \
             another --out, or pass --allow-mixed-numerics to pair them on purpose",
            out.display(),
            conflicts.join(", ")
        );
        mixed |= !conflicts.is_empty();
    }
    for name in names {
        let hashes = PolicyIdentity::of(name, &first.policies[name]);
        let numerics = first.policies[name].numerics.clone();
        let mut episodes = Vec::new();
        let mut seeds = BTreeSet::new();
        for (path, doc) in &shards {
            let p = &doc.policies[name];
            ensure!(
                PolicyIdentity::of(name, p) == hashes,
                "{}: policy {name} ran other weights or ensembling decay m than in {}",
                path.display(),
                first_path.display()
            );
            let why = numerics_differences(p.numerics.as_ref(), numerics.as_ref());
            ensure!(
                why.is_empty() || allow_mixed_numerics,
                "{}: policy {name} ran under other numerics than in {} ({}); its shards are not paired runs. \
                 Rerun the shard on a machine with the same fingerprint, or pass --allow-mixed-numerics",
                path.display(),
                first_path.display(),
                why.join("; ")
            );
            mixed |= !why.is_empty();
            for e in &p.per_episode {
                ensure!(seeds.insert(e.seed), "policy {name}: seed {} is in two shards", e.seed);
            }
            episodes.extend(p.per_episode.iter().cloned());
        }
        let want: BTreeSet<u64> = (0..info.episodes as u64).map(|i| first.seed_start + i).collect();
        let absent: Vec<u64> = want.difference(&seeds).copied().take(5).collect();
        ensure!(absent.is_empty(), "policy {name}: seeds {absent:?}... are in no shard (an unfinished shard?)");
        let extra: Vec<u64> = seeds.difference(&want).copied().take(5).collect();
        ensure!(extra.is_empty(), "policy {name}: seeds {extra:?} lie outside the {} episodes", info.episodes);
        ensure!(
            replace || !target.policies.contains_key(name),
            "{} already holds policy {name}; pass --replace to discard it, or merge into another --out",
            out.display()
        );
        target.mixed_numerics |= mixed;
        target.set_policy(name, episodes, hashes, numerics);
        let cpus = shard_cpus(shards.iter().map(|(_, doc)| &doc.policies[name]));
        target.policies.get_mut(name).context("the merged policy")?.shard_cpus = cpus;
        // The shards' experiment, when they all ran under the same one.
        let stamp = &first.policies[name].experiment;
        if shards.iter().all(|(_, d)| &d.policies[name].experiment == stamp) {
            target.policies.get_mut(name).context("the merged policy")?.experiment = stamp.clone();
        }
    }
    target.save(&output)?;
    Ok(target)
}

/// The distinct CPUs `rows` ran on, in shard order, when there are more
/// than one (a single CPU is the row's own `numerics`).
fn shard_cpus<'a>(rows: impl Iterator<Item = &'a PolicySummary>) -> Vec<Cpu> {
    let mut cpus: Vec<Cpu> = Vec::new();
    for cpu in rows.filter_map(|p| p.numerics.as_ref().map(|n| &n.cpu)) {
        if !cpus.contains(cpu) {
            cpus.push(cpu.clone());
        }
    }
    if cpus.len() > 1 {
        cpus
    } else {
        Vec::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_name_their_own_files() {
        let s = Shard::parse("1/3").unwrap();
        assert_eq!(s.file(Path::new("out/eval.json")), Path::new("out/eval.shard-1-of-3.json"));
        assert!((0..9).filter(|&i| s.owns(i)).eq([1, 4, 7]));
        assert!(Shard::parse("3/3").is_err() && Shard::parse("0/0").is_err() && Shard::parse("x").is_err());
    }
}
