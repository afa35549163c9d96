//! Benchmark of the geometry metrics: accuracy, completeness and Chamfer distance between two
//! clouds of one million points each (both kd-tree builds and both directions of queries, as
//! `talo eval` runs them). Run with `cargo bench --bench chamfer`; `TALO_BENCH_POINTS` changes the
//! cloud size.

use std::time::Instant;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use talo::eval::{GeometrySettings, geometry_metrics};
use talo::geom::Vec3;

/// A street-like cloud: points on a ground plane and two façades along a 200 m road, with noise.
fn street_cloud(rng: &mut ChaCha8Rng, n: usize, noise_m: f64) -> Vec<Vec3> {
    (0..n)
        .map(|i| {
            let along = rng.random::<f64>() * 200.0;
            let across = rng.random::<f64>();
            let surface = match i % 3 {
                0 => Vec3::new(along, -10.0 + 20.0 * across, 0.0),
                1 => Vec3::new(along, -10.0, 12.0 * across),
                _ => Vec3::new(along, 10.0, 12.0 * across),
            };
            surface + Vec3::from_fn(|_, _| noise_m * rng.sample::<f64, _>(StandardNormal))
        })
        .collect()
}

fn main() {
    let n: usize = std::env::var("TALO_BENCH_POINTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let gt = street_cloud(&mut rng, n, 0.02);
    let predicted = street_cloud(&mut rng, n, 0.1);
    println!(
        "chamfer: {n} predicted and {n} ground-truth points, {} rayon threads",
        rayon::current_num_threads()
    );
    let mut seconds = Vec::new();
    let mut cpu_seconds = Vec::new();
    for _ in 0..5 {
        // The metrics take their clouds; the copies are made outside the time.
        let (predicted, gt) = (predicted.clone(), gt.clone());
        let (start, cpu_start) = (Instant::now(), process_cpu_seconds());
        let metrics = geometry_metrics(predicted, gt, &GeometrySettings::default())
            .expect("non-empty clouds");
        seconds.push(start.elapsed().as_secs_f64());
        cpu_seconds.push(process_cpu_seconds() - cpu_start);
        std::hint::black_box(metrics);
    }
    let metrics =
        geometry_metrics(predicted, gt, &GeometrySettings::default()).expect("non-empty clouds");
    seconds.sort_by(f64::total_cmp);
    println!(
        "accuracy {:.4} m, completeness {:.4} m, chamfer {:.4} m",
        metrics.accuracy_m, metrics.completeness_m, metrics.chamfer_m
    );
    println!(
        "time per evaluation: min {:.3} s, median {:.3} s, max {:.3} s (5 runs)",
        seconds[0], seconds[2], seconds[4]
    );
    cpu_seconds.sort_by(f64::total_cmp);
    println!(
        "CPU time per evaluation (all threads): median {:.3} s, i.e. {:.3} s of wall time on {} idle cores",
        cpu_seconds[2],
        cpu_seconds[2] / rayon::current_num_threads() as f64,
        rayon::current_num_threads()
    );
}

/// User plus system CPU time of this process so far, seconds (Linux `/proc/self/stat`; 0 where
/// that cannot be read). Shows the cost on a loaded machine, where wall time overstates it.
fn process_cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the parenthesised command name: state is field 3, utime 14, stime 15.
    let after_name = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    // utime and stime are fields 14 and 15, i.e. positions 11 and 12 after the name.
    (ticks(11) + ticks(12)) / 100.0
}
