//! The SL(4) baseline (VGGT-SLAM's alignment): per consecutive window pair, the 15-DOF projective
//! transform of P³ between the overlap pointmaps, by RANSAC over minimal 5-point DLT hypotheses
//! with Hartley normalisation, refitted in least squares on the inliers and normalised to
//! `|det| = 1`. Points are mapped projectively; camera poses come from decomposing the projected
//! cameras (`K·[R | t]` → R, t), the K factor discarded. A degenerate pair (too few inliers, a
//! homogeneous coordinate near zero) is reported and the run goes on: outdoors this method
//! diverges, which is a result, not a crash.

use indicatif::ProgressBar;
use nalgebra::{DMatrix, Vector4};
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::OnEvent;
use super::pairwise::{PairEstimate, align_pairwise, correspondences};
use super::talo::Outcome;
use crate::error::Result;
use crate::geom::{Mat4, Vec3, apply_projective, normalise_determinant};
use crate::window::SparseWindow;

/// The SL(4) baseline's settings; `Default` as in VGGT-SLAM.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sl4Config {
    pub confidence_percentile: f64,
    /// RANSAC hypotheses per window pair.
    pub hypotheses: usize,
    /// Inlier distance in VGGT's normalised units: a multiple of the previous window's
    /// [`Placed::normalisation`](super::placed::Placed::normalisation), as VGGT-SLAM's 0.01 is of
    /// VGGT's own normalised predictions.
    pub inlier_threshold: f64,
    /// Correspondences RANSAC draws from and scores on (a seeded random subset of the overlap).
    pub max_correspondences: usize,
    pub seed: u64,
    pub rig_averaging: bool,
}

impl Default for Sl4Config {
    fn default() -> Self {
        Sl4Config {
            confidence_percentile: 60.0,
            hypotheses: 300,
            inlier_threshold: 0.01,
            max_correspondences: 20_000,
            seed: 0,
            rig_averaging: true,
        }
    }
}

/// Fewest inliers an SL(4) estimate may rest on.
const MIN_INLIERS: usize = 15;

pub fn align_sl4(
    count: usize,
    load: impl FnMut(usize) -> Result<Option<SparseWindow>>,
    reference_camera: u32,
    config: &Sl4Config,
    progress: &ProgressBar,
    on_event: &mut OnEvent<'_>,
) -> Result<Outcome> {
    let mut pair = 0u64;
    align_pairwise(
        "sl4",
        count,
        load,
        reference_camera,
        config.confidence_percentile,
        config.rig_averaging,
        progress,
        on_event,
        |previous, window, overlap| {
            pair += 1;
            let (in_previous, in_window, _) = correspondences(previous, window, overlap);
            let mut rng =
                ChaCha8Rng::seed_from_u64(config.seed ^ pair.wrapping_mul(0x9E37_79B9_7F4A_7C15));
            let keep: Vec<usize> = if in_window.len() > config.max_correspondences {
                let mut chosen =
                    sample(&mut rng, in_window.len(), config.max_correspondences).into_vec();
                chosen.sort_unstable();
                chosen
            } else {
                (0..in_window.len()).collect()
            };
            let src: Vec<Vec3> = keep.iter().map(|&i| in_window[i]).collect();
            let dst: Vec<Vec3> = keep.iter().map(|&i| in_previous[i]).collect();
            let threshold = config.inlier_threshold * previous.normalisation();
            let (H, inliers) = ransac(&src, &dst, config.hypotheses, threshold, &mut rng)?;
            Ok(PairEstimate {
                T_prev_from_window: H,
                inliers: Some(inliers),
            })
        },
    )
}

/// The projective map `dst ≈ H·src` with the most inliers over `config.hypotheses` minimal
/// samples, refitted on its inliers; with the inlier count. Inliers are within `threshold` of
/// their `dst`.
pub fn ransac(
    src: &[Vec3],
    dst: &[Vec3],
    hypotheses: usize,
    threshold: f64,
    rng: &mut ChaCha8Rng,
) -> std::result::Result<(Mat4, usize), String> {
    if src.len() < MIN_INLIERS {
        return Err(format!(
            "SL(4) needs at least {MIN_INLIERS} correspondences, the overlap has {}",
            src.len()
        ));
    }
    let inliers_of = |H: &Mat4| -> Vec<usize> {
        (0..src.len())
            .filter(|&i| {
                apply_projective(H, &src[i]).is_some_and(|y| (y - dst[i]).norm() < threshold)
            })
            .collect()
    };
    let mut best: Vec<usize> = Vec::new();
    for _ in 0..hypotheses {
        let minimal = sample(rng, src.len(), 5).into_vec();
        let Some(H) = dlt(
            &minimal.iter().map(|&i| src[i]).collect::<Vec<_>>(),
            &minimal.iter().map(|&i| dst[i]).collect::<Vec<_>>(),
        ) else {
            continue;
        };
        let inliers = inliers_of(&H);
        if inliers.len() > best.len() {
            best = inliers;
        }
    }
    if best.len() < MIN_INLIERS {
        return Err(format!(
            "SL(4) has {} inliers of {} (need {MIN_INLIERS})",
            best.len(),
            src.len()
        ));
    }
    let refit = dlt(
        &best.iter().map(|&i| src[i]).collect::<Vec<_>>(),
        &best.iter().map(|&i| dst[i]).collect::<Vec<_>>(),
    )
    .ok_or_else(|| "the SL(4) refit is degenerate".to_string())?;
    let H = normalise_determinant(&refit)
        .ok_or_else(|| "the SL(4) estimate is singular".to_string())?;
    let inliers = inliers_of(&H).len();
    Ok((H, inliers))
}

/// Direct linear transform for `dst ≈ H·src` in P³ (at least 5 pairs), with Hartley normalisation
/// of both sets (centroid at the origin, mean distance √3): each pair gives the three equations
/// `(H x)_i − y_i (H x)_4 = 0`, and `h` is the right singular vector of the least singular value.
pub fn dlt(src: &[Vec3], dst: &[Vec3]) -> Option<Mat4> {
    let (N_src, N_dst) = (hartley(src)?, hartley(dst)?);
    // At least 16 rows, so that the SVD returns all 16 right singular vectors.
    let rows = (3 * src.len()).max(16);
    let mut A = DMatrix::<f64>::zeros(rows, 16);
    for (k, (s, d)) in src.iter().zip(dst).enumerate() {
        let x = N_src * Vector4::new(s.x, s.y, s.z, 1.0);
        let y = N_dst * Vector4::new(d.x, d.y, d.z, 1.0);
        for i in 0..3 {
            for j in 0..4 {
                A[(3 * k + i, 4 * i + j)] = x[j];
                A[(3 * k + i, 12 + j)] = -y[i] * x[j];
            }
        }
    }
    let svd = A.svd(false, true);
    let v_t = svd.v_t?;
    let smallest = svd.singular_values.imin();
    let h = v_t.row(smallest);
    let H_normalised = Mat4::from_fn(|r, c| h[4 * r + c]);
    let H = N_dst.try_inverse()? * H_normalised * N_src;
    H.iter().all(|v| v.is_finite()).then_some(H)
}

/// The similarity moving `points` to their centroid and scaling their mean distance to √3.
fn hartley(points: &[Vec3]) -> Option<Mat4> {
    let centroid = points.iter().sum::<Vec3>() / points.len() as f64;
    let mean_distance =
        points.iter().map(|p| (p - centroid).norm()).sum::<f64>() / points.len() as f64;
    if !(mean_distance > 0.0) {
        return None;
    }
    let s = 3f64.sqrt() / mean_distance;
    Some(Mat4::new(
        s,
        0.0,
        0.0,
        -s * centroid.x,
        0.0,
        s,
        0.0,
        -s * centroid.y,
        0.0,
        0.0,
        s,
        -s * centroid.z,
        0.0,
        0.0,
        0.0,
        1.0,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn projective() -> Mat4 {
        Mat4::new(
            1.1, 0.05, 0.0, 0.3, -0.02, 0.95, 0.1, -0.2, 0.03, 0.0, 1.05, 0.5, 0.01, -0.02, 0.005,
            1.0,
        )
    }

    fn cloud() -> Vec<Vec3> {
        (0..400)
            .map(|i| {
                Vec3::new(
                    (i % 8) as f64 - 3.5,
                    (i / 8 % 7) as f64 * 0.6 - 2.0,
                    (i / 56) as f64 * 0.8 + 2.0 + 0.1 * (i as f64).sin(),
                )
            })
            .collect()
    }

    #[test]
    fn dlt_recovers_a_projective_map_exactly() {
        let H = projective();
        let src = cloud();
        let dst: Vec<Vec3> = src
            .iter()
            .map(|p| apply_projective(&H, p).unwrap())
            .collect();
        // Five points in general position (no four coplanar).
        let pick = [0, 13, 130, 251, 389];
        let found = dlt(&pick.map(|i| src[i]), &pick.map(|i| dst[i])).unwrap();
        for (s, d) in src.iter().zip(&dst) {
            let e = (apply_projective(&found, s).unwrap() - d).norm();
            assert!(e < 1e-8, "error {e}");
        }
    }

    #[test]
    fn ransac_ignores_outliers_and_normalises_the_determinant() {
        let H = projective();
        let src = cloud();
        let mut dst: Vec<Vec3> = src
            .iter()
            .map(|p| apply_projective(&H, p).unwrap())
            .collect();
        for d in dst.iter_mut().step_by(4) {
            *d += Vec3::new(0.5, -0.4, 0.3);
        }
        let config = Sl4Config::default();
        let (found, inliers) = ransac(
            &src,
            &dst,
            config.hypotheses,
            config.inlier_threshold,
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        assert_eq!(inliers, 300);
        assert!((found.determinant().abs() - 1.0).abs() < 1e-9);
        for (i, s) in src.iter().enumerate().filter(|(i, _)| i % 4 != 0) {
            assert!((apply_projective(&found, s).unwrap() - dst[i]).norm() < 1e-6);
        }
        assert!(
            ransac(
                &src[..10],
                &dst[..10],
                config.hypotheses,
                config.inlier_threshold,
                &mut ChaCha8Rng::seed_from_u64(1)
            )
            .is_err(),
            "too few correspondences"
        );
    }

    #[test]
    fn ransac_approximates_the_map_from_noisy_points_with_outliers() {
        let H = projective();
        let src = cloud();
        let mut dst: Vec<Vec3> = src
            .iter()
            .map(|p| apply_projective(&H, p).unwrap())
            .collect();
        for (i, d) in dst.iter_mut().enumerate() {
            let k = i as f64;
            *d += 0.002 * Vec3::new((1.3 * k).sin(), (2.1 * k).cos(), (0.7 * k).sin());
            if i % 6 == 0 {
                *d += Vec3::new(-0.3, 0.6, 0.2);
            }
        }
        let config = Sl4Config::default();
        let (found, inliers) = ransac(
            &src,
            &dst,
            config.hypotheses,
            config.inlier_threshold,
            &mut ChaCha8Rng::seed_from_u64(2),
        )
        .unwrap();
        assert!(inliers > 300, "{inliers}");
        let worst = src
            .iter()
            .map(|p| {
                (apply_projective(&found, p).unwrap() - apply_projective(&H, p).unwrap()).norm()
            })
            .fold(0.0, f64::max);
        assert!(worst < 0.01, "{worst}");
    }
}
