//! Waymo v1: any bytes as a segment's `.tfrecord`, framed, decoded as `Frame` protos and ingested
//! (cameras, calibrations, poses, range images) into a scratch scene folder.
#![no_main]

use libfuzzer_sys::fuzz_target;
use talo::ingest::waymo::{self, WaymoOptions};

fuzz_target!(|data: &[u8]| {
    let path = talo_fuzz::input_file("segment.tfrecord", data);
    let out = talo_fuzz::output_folder("scene");
    let _ = waymo::ingest(
        &path,
        &out,
        &WaymoOptions::default(),
        &talo_fuzz::progress(),
    );
});
