//! A window's cached predictions (`windows/wNNNNN.npz`, `reconstruct --predictions`), full or in
//! the cache's compact layout: any bytes, read whole and, as `export` reads a window's own
//! images, for the images of even frames alone; and read as a file known by its hash (as a cached
//! file read again is), whose arrays' CRC-32s are not checked, so that the mutations reach the
//! decoding of the arrays' values.
#![no_main]

use std::io::Cursor;
use std::path::Path;

use libfuzzer_sys::fuzz_target;
use talo::window::{WindowFile, read_window, read_window_images};

fuzz_target!(|data: &[u8]| {
    let path = Path::new("w00000.npz");
    let _ = read_window(path, Cursor::new(data), None);
    let even = |frame: u32, _camera: u32| frame % 2 == 0;
    let _ = read_window_images(path, Cursor::new(data), None, Some(&even));
    let known = WindowFile::of(data);
    let _ = read_window_images(path, Cursor::new(data), Some(&known), Some(&even));
});
