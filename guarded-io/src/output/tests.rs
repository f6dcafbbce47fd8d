use super::*;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gio-out-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn refusal(result: Result<Output>) -> OutputError {
    result.unwrap_err().downcast::<OutputError>().expect("an OutputError")
}

fn names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).collect();
    names.sort();
    names
}

#[test]
fn an_existing_file_is_refused_unless_the_user_says_replace() {
    let dir = scratch("exists");
    let path = dir.join("notes.txt");
    std::fs::write(&path, b"mine").unwrap();
    let err = refusal(Output::file(&path).replace(false).open());
    assert!(matches!(err, OutputError::Exists { .. }));
    assert!(err.to_string().contains("pass --replace to replace it, or choose another --out"), "{err}");
    let err = refusal(Output::file(&path).open());
    assert!(err.to_string().ends_with("choose another --out, or move it away"), "{err}");
    assert_eq!(std::fs::read(&path).unwrap(), b"mine");
    let out = Output::file(&path).replace(true).open().unwrap();
    assert!(out.existed());
    out.write(b"new").unwrap();
    drop(out);
    assert_eq!(std::fs::read(&path).unwrap(), b"new");
    assert_eq!(names(&dir), ["notes.txt"], "no lock and no temporary stay");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn links_trailing_slashes_and_kinds_are_refused_before_any_work() {
    let dir = scratch("kinds");
    let target = dir.join("real.json");
    std::fs::write(&target, b"{}").unwrap();
    let link = dir.join("link.json");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let err = refusal(Output::file(&link).replace(true).open());
    assert!(matches!(err, OutputError::Symlink { .. }), "{err}");
    assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
    let slash = PathBuf::from(format!("{}/new/", dir.display()));
    let err = refusal(Output::file(&slash).open());
    assert!(matches!(err, OutputError::TrailingSlash { .. }), "{err}");
    assert!(!dir.join("new").exists(), "nothing is created for a refused output");
    assert!(matches!(refusal(Output::file(&dir).open()), OutputError::FolderWhereFileGoes { .. }));
    assert!(matches!(refusal(Output::folder(&target).open()), OutputError::FileWhereFolderGoes { .. }));
    let err = refusal(Output::file(&target.join("x.json")).open());
    assert!(matches!(err, OutputError::ParentNotFolder { .. }), "{err}");
    assert!(matches!(refusal(Output::file(Path::new("..")).open()), OutputError::NoFileName { .. }));
    // A folder named with a trailing slash is that folder.
    let out = Output::folder(&slash).open().unwrap();
    assert_eq!(out.path(), dir.join("new"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_folder_output_starts_only_empty_unless_told_and_keeps_what_it_does_not_name() {
    let dir = scratch("folder");
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("mine.txt"), b"mine").unwrap();
    let err = refusal(Output::folder(&run).resume(false).open());
    assert!(err.to_string().contains("already holds 1 entries (mine.txt)"), "{err}");
    assert!(err.to_string().contains("--resume to continue it"), "{err}");
    let out = Output::folder(&run).resume(true).open().unwrap();
    out.write_in("a/b.json", b"1").unwrap();
    out.write_json_in("c.json", &serde_json::json!({"k": 1})).unwrap();
    out.replace_folder_in("last", |tmp| Ok(std::fs::write(tmp.join("w"), b"2")?)).unwrap();
    assert!(matches!(
        out.write_in("../escape", b"x").unwrap_err().downcast::<OutputError>(),
        Ok(OutputError::Outside { .. })
    ));
    drop(out);
    assert_eq!(names(&run), ["a", "c.json", "last", "mine.txt"]);
    assert_eq!(std::fs::read(run.join("mine.txt")).unwrap(), b"mine");
    assert_eq!(std::fs::read_to_string(run.join("c.json")).unwrap(), "{\n  \"k\": 1\n}\n");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_failed_write_leaves_the_old_file_and_no_temporary() {
    let dir = scratch("failed");
    let path = dir.join("eval.json");
    std::fs::write(&path, b"old").unwrap();
    let out = Output::file(&path).continues().open().unwrap();
    let err = out.write_with(|tmp| {
        std::fs::write(tmp, b"half")?;
        anyhow::bail!("killed halfway")
    });
    assert!(format!("{:#}", err.unwrap_err()).contains("killed halfway"));
    drop(out);
    assert_eq!(std::fs::read(&path).unwrap(), b"old");
    assert_eq!(names(&dir), ["eval.json"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn side_files_are_reserved_up_front_under_the_same_checks() {
    let dir = scratch("side");
    let path = dir.join("eval.json");
    std::fs::write(dir.join("adaptive_mcu.console.log"), b"user's log").unwrap();
    let err = refusal(Output::file(&path).side("adaptive_mcu.console.log").open());
    assert!(matches!(err, OutputError::Exists { .. }), "{err}");
    assert!(!path.exists());
    // A command that continues its own file still refuses a side file it was not told to replace.
    let err = refusal(Output::file(&path).continues().side("adaptive_mcu.console.log").open());
    assert!(matches!(err, OutputError::Exists { .. }), "{err}");
    Output::file(&path).continues().replace(true).side("adaptive_mcu.console.log").open().unwrap();
    std::fs::remove_file(dir.join("adaptive_mcu.console.log")).unwrap();
    let out = Output::file(&path).side("adaptive_mcu.console.log").open().unwrap();
    let side = out.side("adaptive_mcu.console.log").unwrap();
    out.write_side(&side, b"log").unwrap();
    assert!(out.side("other.log").is_err());
    assert!(out.write_side(&dir.join("other.log"), b"x").is_err());
    drop(out);
    std::fs::remove_dir_all(&dir).unwrap();
}
