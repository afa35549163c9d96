//! PLY clouds (`talo eval --gt-cloud`, a run's `map.ply`): any bytes as a `.ply` file.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = talo_fuzz::input_file("cloud.ply", data);
    let _ = talo::run::ply::read_ply(&path);
});
