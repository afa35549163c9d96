//! Trajectory metrics (DESIGN.md §7, paper §4.1): the estimated camera centres are aligned to the
//! ground truth by Umeyama (Sim(3) by default, SE(3) or none on request); ATE is the RMSE of the
//! position errors after alignment, RTE and RRE the RMSE over consecutive pose pairs of the
//! translation norm and rotation angle of the relative-pose error
//! `E = inv(inv(G_i)·G_{i+1}) · (inv(P_i)·P_{i+1})` (G ground truth, P aligned estimate), as evo's
//! `evo_ape` and `evo_rpe --delta 1 --delta_unit f` compute them.

use serde::{Deserialize, Serialize};

use crate::geom::{Mat3, Rigid3, Rows4, Sim3, Vec3, align_poses};
use crate::run::tum::TumPose;

/// How the estimated camera centres are aligned to the ground truth before the errors are taken.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TrajAlign {
    /// Umeyama similarity with scale, for models without metric scale (the paper's setting).
    #[default]
    Sim3,
    /// Umeyama rigid transform, for metric models.
    Se3,
    /// No alignment: the estimate is already in ground-truth coordinates.
    None,
}

impl TrajAlign {
    pub fn as_str(self) -> &'static str {
        match self {
            TrajAlign::Sim3 => "sim3",
            TrajAlign::Se3 => "se3",
            TrajAlign::None => "none",
        }
    }
}

/// The catastrophic-failure threshold: ATE above this fraction of the ground-truth path length.
pub const FAILURE_ATE_FRACTION_OF_PATH: f64 = 0.05;

/// The errors of one camera's trajectory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryMetrics {
    /// The camera (run folders) or the estimate's file stem (standalone files).
    pub camera: String,
    /// The alignment applied before the errors were taken.
    pub alignment: TrajAlign,
    /// Number of matched pose pairs the errors are taken over.
    pub poses: usize,
    /// Estimated poses that matched no ground-truth pose (standalone files only; run folders
    /// reject those).
    pub unmatched_poses: usize,
    /// Absolute trajectory error, RMSE of the camera-centre errors after alignment, metres.
    pub ate_m: f64,
    /// Relative translation error, RMSE over consecutive pairs, metres.
    pub rte_m: f64,
    /// Relative rotation error, RMSE over consecutive pairs, degrees.
    pub rre_deg: f64,
    /// Absolute rotation error, RMSE of the angle between each aligned camera's orientation and
    /// its true one, degrees (evo's APE of `angle_deg`). The alignment fits the centres only, so
    /// on a straight drive it leaves the roll about the path loose; this says by how much the
    /// cameras, and the map with them, were turned. Absent from metrics.json of older talos.
    #[serde(default)]
    pub are_deg: f64,
    /// Length of the ground-truth path through the matched poses, metres.
    pub path_length_m: f64,
    /// Catastrophic failure: `ate_m > 0.05 · path_length_m`.
    pub failure: bool,
    /// Scale of the alignment (1 unless `sim3`).
    pub scale: f64,
    /// The alignment as a 4×4 row-major similarity `[s·R t; 0 1]`, estimate to ground-truth world.
    pub T_world_from_estimate: Rows4,
}

/// The errors of an estimate against the ground truth, with the alignment found.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryErrors {
    pub ate_m: f64,
    pub rte_m: f64,
    pub rre_deg: f64,
    pub are_deg: f64,
    pub path_length_m: f64,
    /// Estimate to ground-truth world.
    pub T_world_from_estimate: Sim3,
}

/// An alignment of estimated camera centres to the ground truth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alignment {
    /// Estimate to ground-truth world.
    pub T_world_from_estimate: Sim3,
    /// The centres lie on a line, which leaves Umeyama's rotation about it free; it was then
    /// taken from the camera orientations instead (see [`align_trajectory`]).
    pub collinear: bool,
}

/// The alignment of `est` to `gt` (paired poses) by [`align_poses`] (Umeyama on the camera
/// centres, as evo computes it, with the rotation about a straight path taken from the camera
/// orientations); `None` when it is undetermined (fewer than 3 pairs, or centres that all
/// coincide).
pub fn align_trajectory(gt: &[Rigid3], est: &[Rigid3], align: TrajAlign) -> Option<Alignment> {
    if gt.len() != est.len() || gt.len() < 2 {
        return None;
    }
    let with_scale = match align {
        TrajAlign::None => {
            return Some(Alignment {
                T_world_from_estimate: Sim3::identity(),
                collinear: false,
            });
        }
        TrajAlign::Sim3 => true,
        TrajAlign::Se3 => false,
    };
    let found = align_poses(est, gt, with_scale)?;
    Some(Alignment {
        T_world_from_estimate: found.T_dst_from_src,
        collinear: found.collinear,
    })
}

/// ATE, RTE, RRE, ARE and the path length of paired poses after `alignment` (estimate to ground
/// truth). Pairs are taken in the given order; RTE and RRE need at least 2 poses (else 0).
pub fn errors_after_alignment(gt: &[Rigid3], est: &[Rigid3], alignment: &Sim3) -> TrajectoryErrors {
    let aligned: Vec<Rigid3> = est.iter().map(|p| alignment.transform_pose(p)).collect();
    let ate_m = rmse(
        gt.iter()
            .zip(&aligned)
            .map(|(g, p)| (g.translation - p.translation).norm()),
    );
    let are_deg = rmse(
        gt.iter()
            .zip(&aligned)
            .map(|(g, p)| rotation_angle_deg_precise(&(g.rotation.transpose() * p.rotation))),
    );
    let relative = |a: &Rigid3, b: &Rigid3| a.inverse() * *b;
    let errors: Vec<Rigid3> = gt
        .windows(2)
        .zip(aligned.windows(2))
        .map(|(g, p)| relative(&g[0], &g[1]).inverse() * relative(&p[0], &p[1]))
        .collect();
    let rte_m = rmse(errors.iter().map(|e| e.translation.norm()));
    let rre_deg = rmse(
        errors
            .iter()
            .map(|e| rotation_angle_deg_precise(&e.rotation)),
    );
    let path_length_m = gt
        .windows(2)
        .map(|g| (g[1].translation - g[0].translation).norm())
        .sum();
    TrajectoryErrors {
        ate_m,
        rte_m,
        rre_deg,
        are_deg,
        path_length_m,
        T_world_from_estimate: *alignment,
    }
}

/// Aligns (see [`align_trajectory`]) and takes the errors; `None` when the alignment is
/// undetermined.
pub fn trajectory_errors(
    gt: &[Rigid3],
    est: &[Rigid3],
    align: TrajAlign,
) -> Option<TrajectoryErrors> {
    let alignment = align_trajectory(gt, est, align)?;
    Some(errors_after_alignment(
        gt,
        est,
        &alignment.T_world_from_estimate,
    ))
}

impl TrajectoryMetrics {
    /// The reported metrics of `errors` for `camera`.
    pub fn new(
        camera: &str,
        alignment: TrajAlign,
        poses: usize,
        unmatched_poses: usize,
        errors: &TrajectoryErrors,
    ) -> TrajectoryMetrics {
        let similarity = errors.T_world_from_estimate;
        let m = similarity.to_matrix();
        TrajectoryMetrics {
            camera: camera.to_string(),
            alignment,
            poses,
            unmatched_poses,
            ate_m: errors.ate_m,
            rte_m: errors.rte_m,
            rre_deg: errors.rre_deg,
            are_deg: errors.are_deg,
            path_length_m: errors.path_length_m,
            failure: errors.ate_m > FAILURE_ATE_FRACTION_OF_PATH * errors.path_length_m,
            scale: similarity.scale,
            T_world_from_estimate: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
        }
    }
}

/// Pairs of (ground-truth index, estimate index) whose timestamps differ by at most
/// `max_diff_s`, one-to-one (closest pairs first), in ground-truth time order.
pub fn match_by_timestamp(gt: &[TumPose], est: &[TumPose], max_diff_s: f64) -> Vec<(usize, usize)> {
    let mut gt_order: Vec<usize> = (0..gt.len()).collect();
    gt_order.sort_by(|&a, &b| gt[a].timestamp_s.total_cmp(&gt[b].timestamp_s));
    let times: Vec<f64> = gt_order.iter().map(|&i| gt[i].timestamp_s).collect();
    // Every estimate's candidates: the nearest ground-truth times on either side.
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for (e, pose) in est.iter().enumerate() {
        let at = times.partition_point(|&t| t < pose.timestamp_s);
        for k in [at.wrapping_sub(1), at] {
            if let Some(&t) = times.get(k) {
                let diff = (t - pose.timestamp_s).abs();
                if diff <= max_diff_s {
                    candidates.push((diff, gt_order[k], e));
                }
            }
        }
    }
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let (mut gt_used, mut est_used) = (vec![false; gt.len()], vec![false; est.len()]);
    let mut pairs = Vec::new();
    for (_, g, e) in candidates {
        if !gt_used[g] && !est_used[e] {
            gt_used[g] = true;
            est_used[e] = true;
            pairs.push((g, e));
        }
    }
    pairs.sort_by(|a, b| gt[a.0].timestamp_s.total_cmp(&gt[b.0].timestamp_s));
    pairs
}

fn rmse(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, count) = values.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    if count == 0 {
        0.0
    } else {
        (sum / count as f64).sqrt()
    }
}

/// The rotation angle in degrees, accurate also near 0° and 180° (atan2 of the sine from the
/// skew part and the cosine from the trace, rather than acos of the trace alone).
fn rotation_angle_deg_precise(r: &Mat3) -> f64 {
    let axis = Vec3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    );
    let sin = 0.5 * axis.norm();
    let cos = 0.5 * (r.trace() - 1.0);
    sin.atan2(cos).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::{rotation_from_quat_wxyz, umeyama};

    fn circle(n: usize) -> Vec<Rigid3> {
        (0..n)
            .map(|i| {
                let a = i as f64 * 0.2;
                Rigid3::new(
                    rotation_from_quat_wxyz([(a / 2.0).cos(), 0.0, 0.0, (a / 2.0).sin()]),
                    Vec3::new(10.0 * a.cos(), 10.0 * a.sin(), 0.1 * i as f64),
                )
            })
            .collect()
    }

    fn similarity() -> Sim3 {
        Sim3 {
            scale: 0.37,
            rotation: rotation_from_quat_wxyz([0.9, 0.1, -0.3, 0.2]),
            translation: Vec3::new(4.0, -7.0, 1.5),
        }
    }

    #[test]
    fn a_similarity_transformed_trajectory_has_zero_error_under_sim3() {
        let gt = circle(20);
        let s = similarity();
        let est: Vec<Rigid3> = gt.iter().map(|p| s.transform_pose(p)).collect();
        let errors = trajectory_errors(&gt, &est, TrajAlign::Sim3).unwrap();
        assert!(
            errors.ate_m < 1e-9
                && errors.rte_m < 1e-9
                && errors.rre_deg < 1e-6
                && errors.are_deg < 1e-6,
            "{errors:?}"
        );
        assert!((errors.T_world_from_estimate.scale - 1.0 / 0.37).abs() < 1e-9);
        // Without scale the error cannot vanish; without alignment it is large.
        assert!(trajectory_errors(&gt, &est, TrajAlign::Se3).unwrap().ate_m > 1.0);
        let none = trajectory_errors(&gt, &est, TrajAlign::None).unwrap();
        assert!(none.ate_m > 1.0);
        assert_eq!(none.T_world_from_estimate, Sim3::identity());
    }

    #[test]
    fn known_offsets_give_known_errors() {
        let gt = circle(10);
        // A constant rotation of every estimated camera about its own centre: ATE 0 (centres
        // unchanged) and RRE 0 (z-rotations commute), but the relative translations, seen from the
        // twisted cameras, differ: RTE > 0.
        let twist = rotation_from_quat_wxyz([0.5f64.cos(), 0.0, 0.0, 0.5f64.sin()]);
        let est: Vec<Rigid3> = gt
            .iter()
            .map(|p| Rigid3::new(p.rotation * twist, p.translation))
            .collect();
        let e = trajectory_errors(&gt, &est, TrajAlign::None).unwrap();
        assert!(e.ate_m < 1e-12 && e.rre_deg < 1e-9 && e.rte_m > 0.1);
        // One shifted pose: ATE = sqrt(d² / n).
        let mut shifted = gt.clone();
        shifted[4].translation += Vec3::new(0.0, 0.0, 2.0);
        let e = trajectory_errors(&gt, &shifted, TrajAlign::None).unwrap();
        assert!((e.ate_m - (4.0f64 / 10.0).sqrt()).abs() < 1e-12);
        // Two of the nine relative motions change, each by exactly the shift.
        assert!((e.rte_m - (2.0 * 4.0f64 / 9.0).sqrt()).abs() < 1e-12);
        let length: f64 = (1..10)
            .map(|i| (gt[i].translation - gt[i - 1].translation).norm())
            .sum();
        assert!((e.path_length_m - length).abs() < 1e-12);
    }

    #[test]
    fn precise_angle_agrees_with_the_trace_formula_and_resolves_tiny_angles() {
        for degrees in [1e-7f64, 1e-3, 0.5, 45.0, 179.0] {
            let h = degrees.to_radians() / 2.0;
            let r = rotation_from_quat_wxyz([h.cos(), h.sin() * 0.6, 0.0, h.sin() * 0.8]);
            let found = rotation_angle_deg_precise(&r);
            assert!(
                (found - degrees).abs() < 1e-9 * degrees.max(1.0),
                "{degrees}: {found}"
            );
        }
    }

    #[test]
    fn a_straight_drive_takes_the_rotation_about_the_road_from_the_orientations() {
        // Centres on a line: Umeyama alone may spin the estimate about it; the orientations fix it.
        let gt: Vec<Rigid3> = circle(8)
            .into_iter()
            .enumerate()
            .map(|(i, p)| Rigid3::new(p.rotation, Vec3::new(2.0 * i as f64, -1.0, 0.5)))
            .collect();
        let s = similarity();
        let est: Vec<Rigid3> = gt.iter().map(|p| s.transform_pose(p)).collect();
        let found = align_trajectory(&gt, &est, TrajAlign::Sim3).unwrap();
        assert!(found.collinear);
        let truth = s.inverse();
        let T = found.T_world_from_estimate;
        assert!((T.rotation - truth.rotation).abs().max() < 1e-9, "{T:?}");
        assert!((T.translation - truth.translation).norm() < 1e-9);
        assert!((T.scale - truth.scale).abs() < 1e-12);
        // A curved drive is not collinear, and Umeyama's own answer is kept.
        let curved = circle(8);
        let est: Vec<Rigid3> = curved.iter().map(|p| s.transform_pose(p)).collect();
        let found = align_trajectory(&curved, &est, TrajAlign::Se3).unwrap();
        assert!(!found.collinear);
        let centres = |poses: &[Rigid3]| poses.iter().map(|p| p.translation).collect::<Vec<_>>();
        assert_eq!(
            found.T_world_from_estimate,
            umeyama(&centres(&est), &centres(&curved), false).unwrap()
        );
    }

    #[test]
    fn degenerate_alignment_gives_none() {
        let p = Rigid3::identity();
        assert!(trajectory_errors(&[p, p, p], &[p, p, p], TrajAlign::Sim3).is_none());
        assert!(trajectory_errors(&[p], &[p], TrajAlign::None).is_none());
    }

    #[test]
    fn timestamps_match_one_to_one_within_the_tolerance() {
        let pose = |t: f64| TumPose::new(t, Rigid3::identity());
        let gt: Vec<TumPose> = [0.0, 1.0, 2.0, 3.0].map(pose).to_vec();
        let est: Vec<TumPose> = [2.004, 0.001, 1.5, 1.002, 0.999, 9.0].map(pose).to_vec();
        let pairs = match_by_timestamp(&gt, &est, 0.01);
        assert_eq!(pairs, vec![(0, 1), (1, 4), (2, 0)]);
    }

    #[test]
    fn cameras_turned_in_place_show_in_the_absolute_rotation_error() {
        // Every camera turned by the same 2° about its own centre, in the world frame: the
        // centres, and so the alignment and the ATE, are untouched, consecutive cameras still
        // agree in rotation (RRE 0), and the absolute rotation error is the turn.
        let gt = circle(20);
        let turn = nalgebra::Rotation3::from_axis_angle(
            &nalgebra::Unit::new_normalize(Vec3::new(1.0, -2.0, 0.5)),
            2f64.to_radians(),
        )
        .into_inner();
        let est: Vec<Rigid3> = gt
            .iter()
            .map(|p| Rigid3::new(turn * p.rotation, p.translation))
            .collect();
        let errors = trajectory_errors(&gt, &est, TrajAlign::Sim3).unwrap();
        assert!(errors.ate_m < 1e-9 && errors.rre_deg < 1e-9, "{errors:?}");
        assert!((errors.are_deg - 2.0).abs() < 1e-9, "{errors:?}");
        let exact = trajectory_errors(&gt, &gt, TrajAlign::Sim3).unwrap();
        assert!(exact.are_deg < 1e-9, "{exact:?}");
    }

    #[test]
    fn failure_flag_is_ate_over_five_percent_of_the_path() {
        let errors = |ate_m| TrajectoryErrors {
            ate_m,
            rte_m: 0.0,
            rre_deg: 0.0,
            are_deg: 0.0,
            path_length_m: 100.0,
            T_world_from_estimate: Sim3::identity(),
        };
        assert!(!TrajectoryMetrics::new("c", TrajAlign::Sim3, 3, 0, &errors(5.0)).failure);
        assert!(TrajectoryMetrics::new("c", TrajAlign::Sim3, 3, 0, &errors(5.01)).failure);
    }
}
