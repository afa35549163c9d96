//! A run folder's `alignment.json` (read back by `talo export`): any bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let dir = talo_fuzz::input_folder("run", &[("alignment.json", data)]);
    let _ = talo::run::Alignment::read(&dir);
});
