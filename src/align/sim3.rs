//! The Sim(3) baseline (VGGT-Long's alignment): per consecutive window pair, the similarity
//! between the overlap pointmaps (pixel-identical correspondences confident in both windows) by
//! weighted Umeyama with Huber IRLS, weights `√(c_prev · c_cur)`; the scale is estimated for
//! non-metric models only.

use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use super::OnEvent;
use super::pairwise::{PairEstimate, align_pairwise, correspondences};
use super::talo::Outcome;
use crate::error::Result;
use crate::geom::{Sim3, Vec3, umeyama_weighted};
use crate::window::SparseWindow;

/// The Sim(3) baseline's settings; `Default` as in VGGT-Long.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sim3Config {
    pub confidence_percentile: f64,
    /// Estimate the scale (models without metric scale).
    pub estimate_scale: bool,
    /// Huber threshold in VGGT's normalised units: a multiple of the previous window's
    /// [`Placed::normalisation`](super::placed::Placed::normalisation), as VGGT-Long's 0.1 is of
    /// VGGT's own normalised predictions.
    pub huber_delta: f64,
    /// Reweighting iterations after the first fit.
    pub iterations: usize,
    pub rig_averaging: bool,
}

impl Default for Sim3Config {
    fn default() -> Self {
        Sim3Config {
            confidence_percentile: 60.0,
            estimate_scale: true,
            huber_delta: 0.1,
            iterations: 10,
            rig_averaging: true,
        }
    }
}

pub fn align_sim3(
    count: usize,
    load: impl FnMut(usize) -> Result<Option<SparseWindow>>,
    reference_camera: u32,
    config: &Sim3Config,
    progress: &ProgressBar,
    on_event: &mut OnEvent<'_>,
) -> Result<Outcome> {
    align_pairwise(
        "sim3",
        count,
        load,
        reference_camera,
        config.confidence_percentile,
        config.rig_averaging,
        progress,
        on_event,
        |previous, window, overlap| {
            let (in_previous, in_window, weights) = correspondences(previous, window, overlap);
            let delta = config.huber_delta * previous.normalisation();
            let similarity = huber_umeyama(&in_window, &in_previous, &weights, delta, config)
                .ok_or_else(|| {
                    format!(
                        "Sim(3) is degenerate on {} correspondences",
                        in_window.len()
                    )
                })?;
            Ok(PairEstimate {
                T_prev_from_window: similarity.to_matrix(),
                inliers: None,
            })
        },
    )
}

/// `T_dst_from_src` by iteratively reweighted Umeyama with Huber weights on the residuals (Huber
/// threshold `delta`, in `dst`'s units).
pub fn huber_umeyama(
    src: &[Vec3],
    dst: &[Vec3],
    base_weights: &[f64],
    delta: f64,
    config: &Sim3Config,
) -> Option<Sim3> {
    let mut similarity = umeyama_weighted(src, dst, base_weights, config.estimate_scale)?;
    let mut weights = base_weights.to_vec();
    for _ in 0..config.iterations {
        for ((w, base), (s, d)) in weights
            .iter_mut()
            .zip(base_weights)
            .zip(src.iter().zip(dst))
        {
            let residual = (d - similarity.transform_point(s)).norm();
            *w = base
                * if residual <= delta {
                    1.0
                } else {
                    delta / residual
                };
        }
        similarity = umeyama_weighted(src, dst, &weights, config.estimate_scale)?;
    }
    Some(similarity)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huber_irls_recovers_a_known_similarity_despite_20_percent_gross_outliers() {
        let truth = Sim3 {
            scale: 1.7,
            rotation: nalgebra::Rotation3::from_euler_angles(0.1, 0.4, -0.2).into_inner(),
            translation: Vec3::new(1.0, -2.0, 0.5),
        };
        let src: Vec<Vec3> = (0..500)
            .map(|i| {
                Vec3::new(
                    (i % 10) as f64,
                    (i / 10 % 10) as f64 * 0.7,
                    (i / 100) as f64 * 1.3,
                )
            })
            .collect();
        let mut dst: Vec<Vec3> = src.iter().map(|p| truth.transform_point(p)).collect();
        for (i, d) in dst.iter_mut().enumerate().filter(|(i, _)| i % 5 == 0) {
            *d += Vec3::new(5.0 + (i % 3) as f64, 3.0, -4.0 - (i % 7) as f64);
        }
        let weights = vec![1.0; src.len()];
        let plain = umeyama_weighted(&src, &dst, &weights, true).unwrap();
        let robust = huber_umeyama(
            &src,
            &dst,
            &weights,
            0.1,
            &Sim3Config {
                iterations: 30,
                ..Sim3Config::default()
            },
        )
        .unwrap();
        let error =
            |s: &Sim3| (s.translation - truth.translation).norm() + (s.scale - truth.scale).abs();
        assert!(
            error(&robust) < 0.1 * error(&plain),
            "robust {} plain {}",
            error(&robust),
            error(&plain)
        );
        assert!(
            crate::geom::rotation_angle_deg(&(robust.rotation.transpose() * truth.rotation)) < 0.5
        );
        assert!(
            (robust.scale - truth.scale).abs() < 0.02,
            "{}",
            robust.scale
        );
        let metric = huber_umeyama(
            &src,
            &src,
            &weights,
            0.1,
            &Sim3Config {
                estimate_scale: false,
                ..Sim3Config::default()
            },
        )
        .unwrap();
        assert_eq!(metric.scale, 1.0);
    }
}
