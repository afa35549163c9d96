//! Shared helpers of the integration tests: the `talo` binary, scratch folders, and the Python
//! oracles (numpy, evo, plyfile) that `tools/test.sh` installs.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the `talo` binary with `args`.
pub fn talo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_talo"))
        .args(args)
        .output()
        .expect("the talo binary runs")
}

/// `talo -q synth -o DIR ARGS…`, failing the test if it fails.
pub fn synth(dir: impl AsRef<Path>, args: &[&str]) {
    let dir = dir.as_ref().to_str().expect("a UTF-8 path");
    let mut all = vec!["-q", "synth", "-o", dir];
    all.extend_from_slice(args);
    let output = talo(&all);
    assert!(output.status.success(), "{}", describe(&output));
}

/// Stdout and stderr of an output, for assertion messages.
pub fn describe(output: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        output.status.code(),
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// A fresh, empty scratch folder under the target directory, unique to `name`.
pub fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// Whether a Python oracle check can run: `python3 -c "import MODULE"` works. When the oracles are
/// required (`TALO_REQUIRE_ORACLES=1`, set by tools/test.sh) a missing one fails the test; otherwise
/// the test is skipped with a message.
pub fn python_has(module: &str) -> bool {
    let found = Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .output()
        .is_ok_and(|o| o.status.success());
    if !found {
        assert!(
            std::env::var("TALO_REQUIRE_ORACLES").is_err(),
            "the Python module {module} is required (run tools/test.sh)"
        );
        eprintln!("skipped: Python module {module} not available (tools/test.sh installs it)");
    }
    found
}

/// Runs `python3 -c SCRIPT ARGS…` and returns its stdout, failing the test on a non-zero exit.
pub fn python(script: &str, args: &[&str]) -> String {
    let output = Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .expect("python3 runs");
    assert!(
        output.status.success(),
        "python failed:\n{}",
        describe(&output)
    );
    String::from_utf8(output.stdout).expect("utf-8 output")
}

/// What a path held before a command ran: absent, or every file below it (itself, for a file)
/// with its bytes, by path relative to it.
#[derive(Debug, PartialEq)]
pub struct Snapshot(Option<std::collections::BTreeMap<PathBuf, Vec<u8>>>);

impl Snapshot {
    pub fn of(path: &Path) -> Snapshot {
        fn walk(root: &Path, at: &Path, out: &mut std::collections::BTreeMap<PathBuf, Vec<u8>>) {
            let relative = at.strip_prefix(root).unwrap_or(at).to_path_buf();
            if at.is_dir() {
                out.insert(relative, Vec::new());
                let mut entries: Vec<PathBuf> = std::fs::read_dir(at)
                    .expect("a readable folder")
                    .map(|e| e.expect("a folder entry").path())
                    .collect();
                entries.sort();
                for entry in entries {
                    walk(root, &entry, out);
                }
            } else {
                out.insert(relative, std::fs::read(at).unwrap_or_default());
            }
        }
        if std::fs::symlink_metadata(path).is_err() {
            return Snapshot(None);
        }
        let mut files = std::collections::BTreeMap::new();
        walk(path, path, &mut files);
        Snapshot(Some(files))
    }
}

/// The temporary files and folders of talo's atomic writes (`.NAME.tmpPID`, `.NAME.partialPID`)
/// in `dir`, and below it if `deep`.
pub fn temporaries(dir: &Path, deep: bool) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return found;
    };
    for entry in entries.filter_map(|e| e.ok()) {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        let temporary = name.starts_with('.')
            && ["tmp", "partial"].iter().any(|kind| {
                name.rsplit_once(kind).is_some_and(|(_, pid)| {
                    !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit())
                })
            });
        if temporary {
            found.push(path.clone());
        }
        if deep && path.is_dir() {
            found.extend(temporaries(&path, true));
        }
    }
    found
}

/// The bad-input suite's check: `talo ARGS` on a broken input exits 2 with a message containing
/// every one of `words` (the file's name, the field), and leaves every path of `untouched` as it
/// was (absent stays absent, a folder keeps its files and bytes), with no temporary file left in
/// them (at any depth) or beside them. Returns the stderr.
pub fn refuses(args: &[&str], words: &[&str], untouched: &[&Path]) -> String {
    let before: Vec<Snapshot> = untouched.iter().map(|p| Snapshot::of(p)).collect();
    let output = talo(args);
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert_eq!(
        output.status.code(),
        Some(2),
        "talo {args:?} should refuse its input:\n{}",
        describe(&output)
    );
    for word in words {
        assert!(
            stderr.contains(word),
            "talo {args:?}: the message should name {word:?}:\n{stderr}"
        );
    }
    for (path, before) in untouched.iter().zip(before) {
        assert_eq!(
            Snapshot::of(path),
            before,
            "talo {args:?} changed {} although it refused its input:\n{stderr}",
            path.display()
        );
        let beside = path.parent().unwrap_or(Path::new("."));
        let mut left = temporaries(beside, false);
        left.extend(temporaries(path, true));
        assert!(
            left.is_empty(),
            "talo {args:?} left temporary files {left:?}:\n{stderr}"
        );
    }
    stderr
}
