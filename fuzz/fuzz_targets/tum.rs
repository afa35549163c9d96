//! TUM trajectories (`talo eval --gt`, `export`): any text, as `read_tum` reads it.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = talo::run::tum::parse_tum(&String::from_utf8_lossy(data), Path::new("fuzz.tum"));
});
