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
