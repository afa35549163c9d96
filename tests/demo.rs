//! `talo demo`: the main job on the embedded default runs and says where its outputs are.

mod common;

use common::{describe, scratch, talo};

#[test]
fn demo_writes_a_valid_scene_and_says_where() {
    let dir = scratch("demo");
    let output = talo(&["-q", "demo", dir.to_str().unwrap()]);
    assert!(output.status.success(), "{}", describe(&output));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains(&dir.join("scene").display().to_string()),
        "{stdout}"
    );
    assert!(
        talo(&["validate", dir.join("scene").to_str().unwrap()])
            .status
            .success()
    );
}
