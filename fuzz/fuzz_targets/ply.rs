//! PLY clouds (`talo eval --gt-cloud`, a run's `map.ply`): any bytes as a `.ply` file, read whole
//! and as positions only, which must agree.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = talo_fuzz::input_file("cloud.ply", data);
    let whole = talo::run::ply::read_ply(&path);
    let positions = talo::run::ply::read_ply_positions(&path);
    match (whole, positions) {
        (Ok(cloud), Ok(positions)) => assert_eq!(cloud.positions, positions),
        (Err(_), Err(_)) => {}
        (whole, positions) => panic!(
            "read_ply and read_ply_positions disagree: {:?} against {:?}",
            whole.map(|c| c.len()),
            positions.map(|p| p.len())
        ),
    }
});
