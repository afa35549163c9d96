//! Benchmark of `talo export`'s point writers: a 10-million-point cloud (colours, confidences,
//! frame and camera indices) rendered to binary PLY and to LAS 1.4 in memory. Run with
//! `cargo bench --bench export`; it prints points per second of each (the fastest of 3 passes).

use std::time::Instant;

use talo::export::{ExportCloud, las_bytes};
use talo::geom::Vec3;
use talo::run::ply::{PlyOptions, write_ply_with};

const POINTS: usize = 10_000_000;
const PASSES: usize = 3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut cloud = ExportCloud::with_capacity(POINTS);
    for i in 0..POINTS {
        let t = i as f64 * 1e-5;
        cloud.push(
            Vec3::new(t.sin() * 50.0, t.cos() * 20.0, t),
            [(i % 256) as u8, 128, 7],
            0.5,
            (i / 250_000) as u32,
            (i % 5) as u32,
        );
    }
    let mut best = [f64::INFINITY; 2];
    for _ in 0..PASSES {
        let start = Instant::now();
        let mut bytes = Vec::with_capacity(POINTS * 27 + 512);
        let options = PlyOptions {
            ascii: false,
            frame: Some(&cloud.frame),
            camera: Some(&cloud.camera),
        };
        write_ply_with(&mut bytes, &cloud.cloud, &options)?;
        best[0] = best[0].min(start.elapsed().as_secs_f64());
        let start = Instant::now();
        let las = las_bytes(&cloud, &|frame| Ok(frame as f64 * 0.1), "benchmark")?;
        best[1] = best[1].min(start.elapsed().as_secs_f64());
        assert!(bytes.len() > POINTS && las.len() > POINTS);
    }
    println!(
        "PLY (binary, with indices): {:.3} s, {:.2e} points/s",
        best[0],
        POINTS as f64 / best[0]
    );
    println!(
        "LAS 1.4 (format 7):         {:.3} s, {:.2e} points/s",
        best[1],
        POINTS as f64 / best[1]
    );
    Ok(())
}
