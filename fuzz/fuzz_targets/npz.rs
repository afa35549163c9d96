//! A window's cached predictions (`windows/wNNNNN.npz`, `reconstruct --predictions`): any bytes.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = talo::window::read_window(Path::new("w00000.npz"), std::io::Cursor::new(data), None);
});
