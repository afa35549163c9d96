//! `talo demo`: the main job on the embedded default runs end to end (synthesis, reconstruction
//! with the simulated model and TALO, evaluation) and says where its outputs are.

mod common;

use common::{describe, scratch, talo};

#[test]
fn demo_reconstructs_evaluates_and_says_where() {
    let dir = scratch("demo");
    let output = talo(&["-q", "demo", dir.to_str().unwrap()]);
    assert!(output.status.success(), "{}", describe(&output));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains(&dir.join("scene").display().to_string()),
        "{stdout}"
    );
    assert!(
        stdout.contains(&dir.join("run").display().to_string()),
        "{stdout}"
    );
    assert!(
        stdout.contains("ATE") && stdout.contains("chamfer"),
        "the metrics are printed: {stdout}"
    );
    assert!(
        stdout.contains("F@0.2 m") && stdout.contains("truth error"),
        "the F-score and the truth error are printed beside them: {stdout}"
    );
    assert!(
        talo(&["validate", dir.join("scene").to_str().unwrap()])
            .status
            .success()
    );
    for file in [
        "run.json",
        "alignment.json",
        "trajectory.tum",
        "cameras/FRONT.tum",
        "cameras/SIDE_RIGHT.tum",
        "map.ply",
        "metrics.json",
    ] {
        assert!(dir.join("run").join(file).is_file(), "{file} is written");
    }
    let metrics: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("run/metrics.json")).unwrap()).unwrap();
    let ate = metrics["trajectory"]["ate_m"]
        .as_f64()
        .expect("metrics.json has the ATE");
    let path = metrics["trajectory"]["path_length_m"]
        .as_f64()
        .unwrap_or(76.0);
    assert!(
        ate < 0.05 * path,
        "the demo's trajectory does not fail: ATE {ate} m over {path} m"
    );
    assert_eq!(metrics["trajectory"]["failure"], false);
}
