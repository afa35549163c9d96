//! Benchmark of the TPS fit of one submap-sized problem (N control points, M centres; defaults
//! 8635 and 512, as a 40-frame waymo5 submap at 518×350), and of its application to a window's
//! map points through the lattice (10 images of 70,000 points, as one of that run's windows):
//! `cargo bench --bench tps_fit [-- N M]`.
use std::time::Instant;

use talo::geom::{ThinPlateSpline, Vec3};

fn main() {
    let mut args = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--")) // `cargo bench` passes `--bench`
        .map(|a| a.parse::<usize>().expect("a count"));
    let n = args.next().unwrap_or(8635);
    let m = args.next().unwrap_or(512);
    // A street-like cloud: a ground plane and two façades, warped smoothly.
    let sources: Vec<Vec3> = (0..n)
        .map(|i| {
            let (a, b) = (
                (i as f64 * 0.618_034).fract(),
                (i as f64 * 0.414_214).fract(),
            );
            match i % 3 {
                0 => Vec3::new(40.0 * a - 20.0, 1.5, 60.0 * b),
                1 => Vec3::new(-8.0, 1.5 - 8.0 * a, 60.0 * b),
                _ => Vec3::new(8.0, 1.5 - 8.0 * a, 60.0 * b),
            }
        })
        .collect();
    let targets: Vec<Vec3> = sources
        .iter()
        .map(|p| {
            p + Vec3::new(
                0.1 * (0.1 * p.z).sin(),
                0.05 * (0.2 * p.x).cos(),
                0.02 * p.y,
            )
        })
        .collect();
    let centres: Vec<Vec3> = sources.iter().step_by(n / m).take(m).copied().collect();
    let mut times = Vec::new();
    for _ in 0..7 {
        let started = Instant::now();
        let spline =
            ThinPlateSpline::fit_reduced(&sources, &targets, &centres, 1e-3).expect("a fit");
        times.push(started.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(spline);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "fit_reduced n={n} m={m}: median {:.1} ms (min {:.1}, max {:.1})",
        times[3], times[0], times[6]
    );

    // Ten images of the street seen from along it: each its own cloud, overlapping the others.
    let spline = ThinPlateSpline::fit_reduced(&sources, &targets, &centres, 1e-3).expect("a fit");
    let images: Vec<Vec<f32>> = (0..10)
        .map(|image| {
            (0..70_000)
                .flat_map(|i| {
                    let (a, b) = (
                        (i as f64 * 0.618_034 + image as f64 * 0.1).fract(),
                        (i as f64 * 0.414_214).fract(),
                    );
                    let z = 3.0 * image as f64 + 50.0 * b;
                    let p = match i % 3 {
                        0 => [40.0 * a - 20.0, 1.5, z],
                        1 => [-8.0, 1.5 - 8.0 * a, z],
                        _ => [8.0, 1.5 - 8.0 * a, z],
                    };
                    p.map(|v| v as f32)
                })
                .collect()
        })
        .collect();
    let points = 700_000.0;
    let mut times = Vec::new();
    for _ in 0..7 {
        let mut warped = images.clone();
        let mut clouds: Vec<&mut [f32]> = warped.iter_mut().map(|c| c.as_mut_slice()).collect();
        let started = Instant::now();
        spline.apply_on_lattice(&mut clouds, 0.95, 1 << 24);
        times.push(started.elapsed().as_secs_f64());
        std::hint::black_box(warped);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "apply_on_lattice, 10 images of 70,000 points: median {:.1} ms, {:.1} M points/s",
        times[3] * 1e3,
        points / times[3] * 1e-6
    );
}
