//! The CLI as a new user meets it: for each subcommand, invocations that must
//! be refused. Each runs the real binary in a scratch folder that holds a
//! user's files, must exit non-zero within a few seconds, and must leave
//! every file of the folder as it was: nothing created, changed or deleted
//! (a MUJOCO_LOG.TXT or a half-written output counts).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};

/// The longest a refusal may take (ACT loads in about a second).
const REFUSAL_LIMIT: Duration = Duration::from_secs(20);

/// Every file under `dir`, by path relative to it, with its SHA-256; folders
/// as entries of their own so that a new empty folder shows too.
fn tree(dir: &Path) -> BTreeMap<PathBuf, String> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            let rel = path.strip_prefix(dir).unwrap().to_path_buf();
            if path.is_dir() {
                out.insert(rel, "dir".into());
                stack.push(path);
            } else {
                let bytes = std::fs::read(&path).unwrap();
                out.insert(rel, format!("{:x}", Sha256::digest(&bytes)));
            }
        }
    }
    out
}

/// The scratch folder: a user's notes, a folder of their files, a PNG and a
/// Markdown file without table markers.
fn scratch() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cli-refusals-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("user")).unwrap();
    std::fs::write(dir.join("notes.txt"), b"a user's notes\n").unwrap();
    std::fs::write(dir.join("user").join("data.csv"), b"a,b\n1,2\n").unwrap();
    std::fs::write(dir.join("picture.png"), b"\x89PNG not really").unwrap();
    std::fs::write(dir.join("notes.md"), b"# my notes, no markers\n").unwrap();
    std::fs::write(dir.join("eval.json"), b"{\"not\": \"an eval file\"}\n").unwrap();
    std::fs::write(dir.join("old.ksel"), older_image()).unwrap();
    dir
}

/// The shipped transfer-scripted image as it was before its rewrite as
/// version 4 (no provenance).
fn older_image() -> Vec<u8> {
    let shipped = std::fs::read(repo().join("weights/selector/sim_transfer_cube_scripted.f32.ksel")).unwrap();
    selector_core::encode::with_provenance(&shipped, None).unwrap().as_bytes().to_vec()
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// Runs the binary with `args` in `dir`; returns (exit success, output).
fn run(dir: &Path, args: &[String]) -> (bool, String, Duration) {
    let started = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_host-harness"))
        .args(args)
        .current_dir(dir)
        .env_remove("KSEL_NUMERICS")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if started.elapsed() > REFUSAL_LIMIT {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text, started.elapsed())
}

/// The invocations that must be refused, per subcommand, with a piece of
/// the message each must give.
fn cases() -> Vec<(Vec<String>, &'static str)> {
    let act = repo().join("weights/act/sim_transfer_cube_scripted").display().to_string();
    let image = repo().join("weights/selector/sim_transfer_cube_scripted.f32.ksel").display().to_string();
    let task = "--task=sim_transfer_cube_scripted".to_string();
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let with = |mut v: Vec<String>, extra: &[String]| {
        v.extend_from_slice(extra);
        v
    };
    let act_arg = format!("--act={act}");
    vec![
        // Outputs that are not the command's own.
        (with(s(&["train-selector", "--out=notes.txt"]), &[task.clone(), act_arg.clone()]), "notes.txt"),
        (with(s(&["train-selector", "--out=user"]), &[task.clone(), act_arg.clone()]), "user"),
        // A budget moves the semi-Markov reward's query cost; the paper's has none.
        (
            with(s(&["train-selector", "--out=new_run", "--query-budget=10"]), &[task.clone(), act_arg.clone()]),
            "add --reward semi-markov",
        ),
        (with(s(&["train-act", "--out=notes.txt", "--data=user"]), &[task.clone()]), ""),
        (with(s(&["train-act", "--out=user", "--data=user"]), &[task.clone()]), ""),
        (s(&["export", "--selector=user", "--format=f32", "--out=notes.txt", "--replace"]), ""),
        (s(&["export", "--selector=user", "--format=f32", "--out=notes.txt"]), "exists"),
        (
            with(
                s(&["eval", "--policies=fixed_k100", "--out=eval.json", "--episodes=1"]),
                &[task.clone(), act_arg.clone()],
            ),
            "eval.json",
        ),
        (
            with(
                s(&["eval", "--policies=fixed_k100", "--out=eval.json", "--episodes=1", "--replace"]),
                &[task.clone(), act_arg.clone()],
            ),
            "eval.json",
        ),
        (
            with(
                s(&["eval", "--policies=fixed_k100", "--out=notes.txt", "--episodes=1", "--resume"]),
                &[task.clone(), act_arg.clone()],
            ),
            "notes.txt",
        ),
        (s(&["merge", "user/data.csv", "--out=notes.txt"]), ""),
        (s(&["merge", "missing.json", "--out=new.json"]), "missing.json"),
        (s(&["table", "--results=user", "--out=notes.md"]), "no user/<task>/eval.json"),
        (s(&["plot", "--results=user", "--out=plots"]), "no user/<task>/eval.json"),
        (s(&["record", "--task=sim_transfer_cube_scripted", "--episodes=1", "--out=user"]), "user"),
        (s(&["ship-act", "--act=user", "--out=shipped"]), ""),
        (s(&["import-lerobot", "--policy=user", "--out=imported"]), ""),
        (s(&["import-dataset", "--lerobot=user", "--out=episodes"]), ""),
        (with(s(&["export-lerobot", "--out=user"]), &[act_arg.clone()]), ""),
        (s(&["replay", "--episode=notes.txt", "--out=frames"]), "notes.txt"),
        (
            with(s(&["upgrade-image", "--image=old.ksel", "--out=notes.txt"]), &[task.clone(), act_arg.clone()]),
            "exists",
        ),
        (
            with(
                s(&["upgrade-image", "--image=old.ksel", "--out=notes.txt", "--replace"]),
                &[task.clone(), act_arg.clone()],
            ),
            "notes.txt is not a selector image",
        ),
        // Inputs that are wrong.
        (
            with(s(&["eval", "--policies=fixd_k100", "--out=new.json"]), &[task.clone(), act_arg.clone()]),
            "unknown policy",
        ),
        (
            with(
                s(&["eval", "--policies=fixed_k100", "--ensemble-m=nan", "--out=new.json"]),
                &[task.clone(), act_arg.clone()],
            ),
            "ensemble",
        ),
        (
            with(
                s(&["eval", "--policies=fixed_k100", "--out=new.json", "--episodes=0"]),
                &[task.clone(), act_arg.clone()],
            ),
            "",
        ),
        (
            with(s(&["eval", "--policies=fixed_k100", "--act=user", "--out=new.json"]), &[task.clone()]),
            "not an ACT checkpoint",
        ),
        (
            with(
                s(&["eval", "--out=new.json"]),
                &[task.clone(), act_arg.clone(), format!("--policies=adaptive_q8={image}")],
            ),
            "name it adaptive_f32",
        ),
        (
            with(s(&["eval", "--out=new.json", "--policies=adaptive_f32=notes.txt"]), &[task.clone(), act_arg.clone()]),
            "notes.txt",
        ),
        // A selector trained for another task and ACT.
        (
            with(
                s(&["eval", "--out=new.json", "--task=sim_transfer_cube_human"]),
                &[
                    format!("--act={}", repo().join("weights/act/sim_transfer_cube_human").display()),
                    format!("--policies=adaptive_f32={image}"),
                ],
            ),
            "--allow-selector-mismatch",
        ),
        (
            with(s(&["eval", "--out=new.json", "--policies=oracle_k0_te"]), &[task.clone(), act_arg.clone()]),
            "oracle_k0_te",
        ),
        (
            with(s(&["eval", "--out=new.json", "--policies=oracle_k500_te"]), &[task.clone(), act_arg.clone()]),
            "longer than ACT's chunk",
        ),
        // Oracle labels: never on test or validation seeds, never over a user's file.
        (
            with(s(&["oracle-labels", "--out=labels.json", "--seed-start=100000"]), &[task.clone(), act_arg.clone()]),
            "test (100000+)",
        ),
        (with(s(&["oracle-labels", "--out=notes.txt"]), &[task.clone(), act_arg.clone()]), "--resume"),
        (with(s(&["oracle-labels", "--out=eval.json", "--resume"]), &[task.clone(), act_arg.clone()]), "eval.json"),
        (
            with(s(&["distill-selector", "--labels=notes.txt", "--out=run"]), &[task.clone(), act_arg.clone()]),
            "notes.txt",
        ),
        (
            with(s(&["distill-selector", "--labels=missing.json", "--out=run"]), &[task.clone(), act_arg.clone()]),
            "missing.json",
        ),
        (
            with(s(&["upgrade-image", "--out=new.ksel"]), &[format!("--image={image}"), task.clone(), act_arg.clone()]),
            "already format version 4",
        ),
        (
            with(s(&["upgrade-image", "--image=notes.txt", "--out=new.ksel"]), &[task.clone(), act_arg.clone()]),
            "notes.txt is not a valid selector image",
        ),
        (
            with(
                s(&["upgrade-image", "--image=old.ksel", "--out=new.ksel", "--task=sim_insertion_scripted"]),
                &[act_arg.clone()],
            ),
            "--allow-task-mismatch",
        ),
        (s(&["frontier", "--eval=notes.txt"]), "notes.txt"),
        (s(&["frontier", "--eval=eval.json"]), "eval.json"),
        (
            s(&["render", "--task=sim_transfer_cube_scripted", "--width=100000", "--height=100000", "--out=big.png"]),
            "at most 8192",
        ),
        (s(&["render", "--task=sim_transfer_cube_scripted", "--out=notes.txt"]), ".png"),
        (s(&["scripted-eval", "--task=sim_transfer_cube_scripted", "--episodes=0"]), ""),
        (s(&["--numerics=fast", "numerics"]), "fast"),
        (s(&["--threads=0", "numerics"]), ""),
    ]
}

#[test]
fn refused_invocations_exit_non_zero_quickly_and_touch_nothing() {
    let dir = scratch();
    let mut failures = Vec::new();
    for (args, want) in cases() {
        let before = tree(&dir);
        let (ok, output, took) = run(&dir, &args);
        let after = tree(&dir);
        let line = args.join(" ");
        if ok {
            failures.push(format!("{line}: exited 0\n{output}"));
        }
        if took > REFUSAL_LIMIT {
            failures.push(format!("{line}: still running after {REFUSAL_LIMIT:?}"));
        }
        if before != after {
            let changed: Vec<String> = before
                .keys()
                .chain(after.keys())
                .filter(|k| before.get(*k) != after.get(*k))
                .map(|k| k.display().to_string())
                .collect();
            failures.push(format!("{line}: changed {changed:?}"));
            // Put the folder back for the next case.
            let _ = std::fs::remove_dir_all(&dir);
            scratch();
        }
        if !output.contains(want) {
            failures.push(format!("{line}: the message lacks {want:?}:\n{output}"));
        }
        if output.contains("panicked at") || output.contains("stack backtrace") {
            failures.push(format!("{line}: a panic or native crash instead of a message:\n{output}"));
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    assert!(failures.is_empty(), "{} refusals failed:\n\n{}", failures.len(), failures.join("\n\n"));
}
