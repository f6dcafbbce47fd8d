//! Experiments as data: every committed experiment file is complete and
//! stamps the rows it made, and an experiment runs, resumes as a no-op
//! (its file byte for byte) and merges its shards.

use std::path::{Path, PathBuf};

use host_harness::act::config::Preset;
use host_harness::act::kernels::ActKernels;
use host_harness::act::policy::{ActPolicy, CheckpointConfig, Normalization};
use host_harness::eval::schema::EvalDoc;
use host_harness::experiment::{self, Experiment};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Every experiments/*.toml loads, every run is complete, every policy of
/// its eval files is in one of its runs, and every policy carries the stamp
/// of the experiment file as it is now.
#[test]
fn committed_experiments_are_complete_and_stamp_their_rows() {
    let dir = root().join("experiments");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no experiment files in {}", dir.display());
    // Paths in experiment files are relative to the repository root.
    std::env::set_current_dir(root()).unwrap();
    for file in files {
        let relative = file.strip_prefix(root()).unwrap().to_path_buf();
        let exp = Experiment::load(&relative).unwrap();
        for run in experiment::status(&exp).unwrap() {
            for (name, have, want, stamped) in &run.policies {
                assert_eq!(have, want, "{}: {} {name}", relative.display(), run.out.display());
                assert!(
                    stamped,
                    "{}: {} {name} carries no stamp of the file as it is; rerun `host-harness experiment run {}` \
                     (a no-op resume that re-stamps) and commit",
                    relative.display(),
                    run.out.display(),
                    relative.display()
                );
            }
        }
        assert_eq!(experiment::runner::uncovered(&exp).unwrap(), vec![], "{}", relative.display());
    }
}

#[test]
fn an_experiment_runs_resumes_as_a_no_op_and_merges_its_shards() {
    tch::manual_seed(5);
    let dir = std::env::temp_dir().join(format!("experiment-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let preset = Preset::load("smoke").unwrap();
    let act = ActPolicy::new(&preset.model, Normalization::identity(), tch::Device::Cpu).unwrap();
    let act_dir = dir.join("act");
    act.save(&act_dir, &CheckpointConfig::new(preset.model.clone(), Normalization::identity())).unwrap();
    let (out, shard_out) = (dir.join("eval.json"), dir.join("shards/te.json"));
    // The numerics this test process runs under.
    let mode = host_harness::numerics::current_mode();
    let kernels = ActKernels::DEFAULT.name();
    let threads = tch::get_num_threads();
    let text = format!(
        "description = \"a test\"\nrole = \"validation\"\nseed_start = 200000\n\n\
         [numerics]\nmode = \"{mode}\"\nthreads = {threads}\nact_kernels = \"{kernels}\"\n\n\
         [[run]]\ntask = \"sim_transfer_cube_scripted\"\nout = \"{}\"\nact = \"{}\"\nepisodes = 2\n\
         policies = [\"fixed_k100\"]\n\n\
         [[run]]\ntask = \"sim_transfer_cube_scripted\"\nout = \"{}\"\nact = \"{}\"\nepisodes = 2\n\
         policies = [\"fixed_k50\"]\nshards = 2\nshard_out = \"{}\"\n",
        out.display(),
        act_dir.display(),
        out.display(),
        act_dir.display(),
        shard_out.display()
    );
    let file = dir.join("exp.toml");
    std::fs::write(&file, &text).unwrap();
    let exp = Experiment::load(&file).unwrap();
    experiment::run(&exp, None, None, false, ActKernels::DEFAULT).unwrap();
    let doc = EvalDoc::load(&out).unwrap();
    assert_eq!(doc.policies["fixed_k100"].episodes, 2);
    assert_eq!(doc.policies["fixed_k50"].episodes, 2, "the two shards are merged");
    for p in doc.policies.values() {
        let stamp = p.experiment.as_ref().expect("every row names its experiment");
        assert_eq!((stamp.role.as_str(), stamp.sha256.as_str()), ("validation", exp.sha256.as_str()));
    }
    assert!(experiment::status(&exp).unwrap().iter().all(|r| r.complete()));
    // A second run is a no-op: not a byte of the file changes.
    let before = std::fs::read(&out).unwrap();
    experiment::run(&exp, None, None, false, ActKernels::DEFAULT).unwrap();
    assert_eq!(std::fs::read(&out).unwrap(), before, "a complete experiment's resume rewrote its file");
    // Another version of the file re-stamps the rows, and changes nothing else.
    std::fs::write(&file, format!("# a comment\n{text}")).unwrap();
    let edited = Experiment::load(&file).unwrap();
    experiment::run(&edited, None, None, false, ActKernels::DEFAULT).unwrap();
    let doc = EvalDoc::load(&out).unwrap();
    assert!(doc.policies.values().all(|p| p.experiment.as_ref().unwrap().sha256 == edited.sha256));
    let restamped: EvalDoc = doc.clone();
    let first: EvalDoc = serde_json::from_slice(&before).unwrap();
    for (name, p) in &restamped.policies {
        assert_eq!(p.per_episode, first.policies[name].per_episode, "{name}: re-stamping changed its episodes");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_experiment_file_is_checked_before_it_runs() {
    let dir = std::env::temp_dir().join(format!("experiment-check-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let base = "description = \"d\"\nseed_start = 200000\n[numerics]\nmode = \"portable\"\nthreads = 1\n\
                act_kernels = \"onednn\"\n";
    let run = "[[run]]\ntask = \"sim_transfer_cube_scripted\"\nout = \"o.json\"\nepisodes = 10\npolicies = [\"fixed_k100\"]\n";
    for (text, why) in [
        (format!("role = \"test\"\n{base}{run}"), "are not test seeds"),
        (format!("role = \"validation\"\n{base}{run}shards = 2\n"), "shards and shard_out go together"),
        (format!("role = \"validation\"\n{base}{run}executor = \"gpu\"\n"), "is not host or mcu"),
        (format!("role = \"validation\"\n{base}"), "missing field `run`"),
        (format!("role = \"training\"\n{base}{run}"), "unknown variant `training`"),
        (format!("role = \"validation\"\n{base}{run}episode = 3\n"), "unknown field `episode`"),
        (format!("role = \"validation\"\n{}{run}", base.replace("onednn", "mkl")), "is not aten, onednn or openvino"),
    ] {
        let file = dir.join("bad.toml");
        std::fs::write(&file, text).unwrap();
        let err = format!("{:#}", Experiment::load(&file).unwrap_err());
        assert!(err.contains(why) && err.contains("bad.toml"), "{why}: {err}");
    }
    let err = format!("{:#}", Experiment::load(&dir.join("none.toml")).unwrap_err());
    assert!(err.contains("cannot read the experiment file"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
