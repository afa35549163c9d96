//! LAS clouds (`talo eval --gt-cloud`): any bytes as a `.las` file.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = talo_fuzz::input_file("cloud.las", data);
    let _ = talo::eval::ground_truth::read_cloud_positions(&path);
});
