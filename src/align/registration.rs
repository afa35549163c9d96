//! Point-agnostic submap registration (paper §3.2, eq. 2). Every image two consecutive windows
//! share gives an estimate of the transform between them from the predicted poses alone,
//! `H_i = T_prev_window_from_camera_i · inv(T_window_from_camera_i)`.
//!
//! The paper averages the reference camera's `H_i` (chordal L2 mean rotation, mean translation):
//! [`Registration::Reference`]. On a rig every shared image estimates the same transform (through
//! the rig), so by default ([`Registration::AllImages`]) talo uses them all. The rotation is their weighted chordal L2 mean. A plain mean of the translations would mix
//! estimates whose rotation errors pivot about different camera centres, so each image's
//! translation is taken where that image matters, at the centroid `x̄_i` of the points it sees:
//! `t = Σ w_i (H_i·x̄_i − R·x̄_i) / Σ w_i`, the least-squares translation that carries every
//! image's points where its own `H_i` does. The points serve only as lever arms, never as
//! correspondences between the windows: two windows that disagree about the depth of a surface
//! leave the estimate alone, which keeps the registration point-agnostic. The weights `w_i` are
//! iteratively reweighted (Cauchy, on each image's RMS discrepancy from the consensus over a
//! sample of its points, scaled by their median), so one image with a bad pose does not pull the
//! others.

use rayon::prelude::*;

use super::Registration;
use super::placed::{Overlap, Placed};
use crate::error::{Error, Result};
use crate::geom::{Mat3, Rigid3, Vec3, project_to_so3};

/// Points of each shared image its discrepancy from the consensus is measured on.
const LEVER_POINTS: usize = 256;
/// Most reweighting passes after the first, equally weighted fit (they stop when the estimate
/// settles).
const REWEIGHTING: usize = 50;
/// Cauchy constant (95% efficiency at the normal distribution), in units of the robust scale.
const CAUCHY_C: f64 = 2.385;

/// One shared image's estimate: its `H_i` and its lever points.
struct ImageEstimate<'a> {
    H: Rigid3,
    lever: &'a Lever,
}

/// The centroid of a shared image's confident points and a sample of them, window frame.
struct Lever {
    centroid: Vec3,
    points: Vec<Vec3>,
}

/// The lever points of a window's shared images, in the overlap's order: found once per window
/// pair and rescaled with the window, so that the registrations before and after the scale step
/// walk the images' pixels once. None are needed by [`Registration::Reference`].
pub struct Levers(Vec<Lever>);

impl Levers {
    pub fn of(window: &Placed, overlap: &Overlap, registration: Registration) -> Levers {
        if registration == Registration::Reference {
            return Levers(Vec::new());
        }
        Levers(
            overlap
                .pairs
                .par_iter()
                .map(|&(_, b)| lever_points(window, b))
                .collect(),
        )
    }

    /// The same points after [`Placed::rescale`] by `factor`.
    pub fn rescale(&mut self, factor: f64) {
        for lever in &mut self.0 {
            lever.centroid *= factor;
            lever.points.iter_mut().for_each(|p| *p *= factor);
        }
    }
}

/// `T_prev_window_from_window` of `window` from the poses of the images it shares with `previous`
/// (all of them, or the reference camera's), with `levers` the window's ([`Levers::of`]).
pub fn register(
    previous: &Placed,
    window: &Placed,
    overlap: &Overlap,
    levers: &Levers,
    registration: Registration,
    reference_camera: u32,
) -> Result<Rigid3> {
    let none_shared = || {
        Error::Failed(format!(
            "window {}: no image is shared with window {} (expected overlapping frames, with the reference camera)",
            window.index, previous.index
        ))
    };
    if registration == Registration::Reference {
        let transforms: Vec<Rigid3> = overlap
            .reference_pairs(&previous.prediction, reference_camera)
            .map(|(a, b)| previous.camera_pose(a) * window.camera_pose(b).inverse())
            .collect();
        return Rigid3::mean(&transforms).ok_or_else(none_shared);
    }
    debug_assert_eq!(
        levers.0.len(),
        overlap.pairs.len(),
        "levers of another overlap"
    );
    let images: Vec<ImageEstimate> = overlap
        .pairs
        .iter()
        .zip(&levers.0)
        .map(|(&(a, b), lever)| ImageEstimate {
            H: previous.camera_pose(a) * window.camera_pose(b).inverse(),
            lever,
        })
        .collect();
    if images.is_empty() {
        return Err(none_shared());
    }
    let mut weights = vec![1.0; images.len()];
    let mut H = fit(&images, &weights);
    for _ in 0..REWEIGHTING {
        let residuals: Vec<f64> = images
            .iter()
            .map(|image| rms_discrepancy(&H, &image.H, &image.lever.points))
            .collect();
        let scale = 1.4826 * median(&residuals);
        if !(scale > 0.0) {
            break;
        }
        for (w, r) in weights.iter_mut().zip(&residuals) {
            *w = 1.0 / (1.0 + (r / (CAUCHY_C * scale)).powi(2));
        }
        let next = fit(&images, &weights);
        let change = (next.to_matrix() - H.to_matrix()).abs().max();
        H = next;
        if change < 1e-12 {
            break;
        }
    }
    Ok(H)
}

/// The centroid of image `s`'s confident points and up to [`LEVER_POINTS`] of them, evenly strided
/// through the image, in the window frame; the camera centre alone when none is confident.
fn lever_points(window: &Placed, s: usize) -> Lever {
    let count = window.trusted.images[s].len();
    if count == 0 {
        let centre = window.camera_centre(s);
        return Lever {
            centroid: centre,
            points: vec![centre],
        };
    }
    let centroid = window.confident_points_in_window(s).sum::<Vec3>() / count as f64;
    let stride = count.div_ceil(LEVER_POINTS);
    let points = window
        .confident_points_in_window(s)
        .step_by(stride)
        .collect();
    Lever { centroid, points }
}

/// The weighted chordal L2 mean rotation of the `H_i` and the translation that carries each
/// image's centroid where its `H_i` does, in the weighted least-squares sense.
fn fit(images: &[ImageEstimate], weights: &[f64]) -> Rigid3 {
    let total: f64 = weights.iter().sum();
    let rotation = project_to_so3(
        &images
            .iter()
            .zip(weights)
            .map(|(image, w)| *w * image.H.rotation)
            .sum::<Mat3>(),
    );
    let translation = images
        .iter()
        .zip(weights)
        .map(|(image, w)| {
            let centroid = &image.lever.centroid;
            *w * (image.H.transform_point(centroid) - rotation * centroid)
        })
        .sum::<Vec3>()
        / total;
    Rigid3::new(rotation, translation)
}

fn rms_discrepancy(H: &Rigid3, H_i: &Rigid3, points: &[Vec3]) -> f64 {
    let squared: f64 = points
        .iter()
        .map(|x| (H.transform_point(x) - H_i.transform_point(x)).norm_squared())
        .sum();
    (squared / points.len() as f64).sqrt()
}

fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::super::placed::Placed;
    use super::super::testing::{register_all_images, two_windows, window_pair_truth};
    use super::*;

    #[test]
    fn recovers_the_transform_between_consistent_windows() {
        let (previous, window, overlap, truth) = two_windows(1.0, 0.0);
        let H = register_all_images(&previous, &window, &overlap);
        assert!((H.to_matrix() - truth.to_matrix()).abs().max() < 1e-9);
    }

    #[test]
    fn averages_noisy_pairs_and_refuses_windows_without_shared_images() {
        let (previous, window, overlap, truth) = two_windows(1.0, 0.01);
        let H = register_all_images(&previous, &window, &overlap);
        assert!((H.translation - truth.translation).norm() < 0.05);
        let (p, w) = window_pair_truth();
        for registration in [Registration::AllImages, Registration::Reference] {
            let (p, lonely) = (
                Placed::new(0, crate::window::SparseWindow::of(p.clone()), 60.0).unwrap(),
                Placed::new(1, crate::window::SparseWindow::of(w.clone()), 60.0).unwrap(),
            );
            let none = Overlap {
                pairs: vec![],
                confident: vec![],
            };
            let levers = Levers::of(&lonely, &none, registration);
            assert!(register(&p, &lonely, &none, &levers, registration, 0).is_err());
        }
    }

    #[test]
    fn one_image_with_a_bad_pose_does_not_pull_the_others() {
        let (previous, mut window, overlap, truth) = two_windows(1.0, 0.0);
        // Perturb one shared image's pose in the later window by 2° and half a metre.
        let (_, b) = overlap.pairs[1];
        let T = &mut window.prediction.T_window_from_camera[b];
        let kick = nalgebra::Rotation3::from_euler_angles(0.0, 2f64.to_radians(), 0.0).into_inner();
        *T = Rigid3::new(kick * T.rotation, T.translation + Vec3::new(0.5, 0.0, 0.0));
        let H = register_all_images(&previous, &window, &overlap);
        let angle = crate::geom::rotation_angle_deg(&(H.rotation.transpose() * truth.rotation));
        assert!(
            overlap.pairs.len() >= 4,
            "the corridor windows share four images"
        );
        assert!(angle < 0.05, "rotation off by {angle}°");
        assert!((H.translation - truth.translation).norm() < 0.02);
    }
}
