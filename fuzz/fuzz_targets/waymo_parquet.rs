//! Waymo v2 components: the first byte chooses the component (vehicle pose, camera calibration,
//! LiDAR calibration), the rest is its parquet file, read as `talo ingest waymo` reads it.
#![no_main]

use libfuzzer_sys::fuzz_target;
use talo::ingest::waymo::v2;

fuzz_target!(
    init: {
        // talo turns the parquet crate's panics on corrupt page data into errors (`Batches` in
        // src/ingest/waymo/v2.rs), but libfuzzer-sys's hook aborts at the panic, before it is
        // caught: let those through. Every other panic aborts as before.
        let abort = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !info.location().is_some_and(|l| l.file().contains("/parquet-")) {
                abort(info);
            }
        }));
    },
    |data: &[u8]| {
        let Some((&which, file)) = data.split_first() else {
            return;
        };
        let path = talo_fuzz::input_file("component.parquet", file);
        match which % 3 {
            0 => drop(v2::read_vehicle_poses(&path, None)),
            1 => drop(v2::read_camera_calibrations(&path, None)),
            _ => drop(v2::read_lidar_calibrations(&path, None)),
        }
    }
);
