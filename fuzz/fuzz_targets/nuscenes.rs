//! nuScenes tables: the input is the seven tables `talo ingest nuscenes` reads, in the order of
//! [`talo_fuzz::NUSCENES_TABLES`], separated by NUL bytes (a missing one is `[]`); every scene
//! they name is ingested from a data root that also holds one small JPEG and one LiDAR sweep.
#![no_main]

use libfuzzer_sys::fuzz_target;
use talo::ingest::nuscenes::{Database, NuscenesOptions};

fuzz_target!(|data: &[u8]| {
    let dataroot = talo_fuzz::nuscenes_dataroot(data);
    let Ok(database) = Database::load(&dataroot, "v1.0-mini") else {
        return;
    };
    let options = NuscenesOptions {
        cameras: vec!["CAM_FRONT".into()],
        ..NuscenesOptions::default()
    };
    for name in database.scene_names() {
        let out = talo_fuzz::output_folder("scene");
        let _ = database.ingest_scene(&name, &out, &options, &talo_fuzz::progress());
    }
});
