//! A scene folder's manifest: any bytes as `scene.json`, validated as every command that reads a
//! scene does (schema, references, paths confined to the folder, image headers).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let dir = talo_fuzz::input_folder("scene", &[("scene.json", data)]);
    let _ = talo::scene::validate_scene(&dir);
});
