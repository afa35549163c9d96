//! MCAP recordings: any bytes as a `.mcap` file, listed (`--list`) and ingested into a scratch
//! scene folder with the default options.
#![no_main]

use libfuzzer_sys::fuzz_target;
use talo::ingest::mcap::{self, McapOptions};

fuzz_target!(|data: &[u8]| {
    let path = talo_fuzz::input_file("recording.mcap", data);
    let _ = mcap::list(&path, &talo_fuzz::progress());
    let out = talo_fuzz::output_folder("scene");
    let _ = mcap::ingest(&path, &out, &McapOptions::default(), &talo_fuzz::progress());
});
